"""Child processes supervised by a launcher: start, watch, stop every one, whatever they do.

:class:`ProcessGroup` knows nothing of how a child's command line is built: it takes
:class:`ChildSpec` (name, argv, SCHED_FIFO priority). Each child runs in a process group of
its own (a terminal's Ctrl-C reaches only the launcher, which stops the children in its order)
and gets SIGTERM if the launcher dies (Linux ``PR_SET_PDEATHSIG``). :meth:`ProcessGroup.stop`
sends SIGINT, then SIGTERM after ``grace`` seconds, then SIGKILL after ``term_grace`` more, to
several children at once. :class:`StopSignals` turns SIGINT, SIGTERM and SIGHUP to the launcher
into a request its loops poll. No ROS import.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import subprocess
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any, TextIO

__all__ = ["STOP_GRACE", "Child", "ChildSpec", "ProcessGroup", "StopSignals"]

#: s a child has after SIGINT before SIGTERM, and after SIGTERM before SIGKILL (every node
#: ends within 2 s of either on its own).
STOP_GRACE = (2.0, 1.0)
_PR_SET_PDEATHSIG = 1


@dataclass(frozen=True)
class ChildSpec:
    """What to start: a name (its log is ``<name>.log``), argv, SCHED_FIFO priority (0: none)."""

    name: str
    argv: Sequence[str]
    priority: int = 0


@dataclass
class Child:
    """One started child process and its log."""

    name: str
    proc: subprocess.Popen
    log_path: Path
    log: TextIO
    returncode: int | None = None
    stopped_by: str = ""  # the signal that ended it when SIGINT was not enough

    def poll(self) -> int | None:
        if self.returncode is None:
            self.returncode = self.proc.poll()
        return self.returncode

    def tail(self, lines: int = 20) -> str:
        if not self.log.closed:
            self.log.flush()
        try:
            text = self.log_path.read_text(errors="replace")
        except OSError:
            return ""
        return "\n".join(text.splitlines()[-lines:])


def _preexec(priority: int) -> Any:
    """preexec_fn: SIGTERM when the launcher dies; SCHED_FIFO ``priority`` (> 0) for the whole
    process (set before exec, so every thread it starts inherits it), if allowed."""

    def setup() -> None:
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        if priority > 0:
            with contextlib.suppress(OSError, AttributeError):
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))

    return setup


class ProcessGroup:
    """The children of a launcher, by name, in start order."""

    def __init__(self, env: Mapping[str, str], log_dir: Path,
                 grace: tuple[float, float] = STOP_GRACE) -> None:  # fmt: skip
        self.env = dict(env)
        self.log_dir = Path(log_dir)
        self.grace = grace
        self.children: dict[str, Child] = {}

    def start(self, spec: ChildSpec) -> Child:
        log_path = self.log_dir / f"{spec.name}.log"
        log = open(log_path, "w")  # closed in close()
        log.write(" ".join(spec.argv) + "\n")
        log.flush()
        proc = subprocess.Popen(
            list(spec.argv), stdout=log, stderr=subprocess.STDOUT, env=self.env, text=True,
            preexec_fn=_preexec(spec.priority), process_group=0,
        )  # fmt: skip
        child = self.children[spec.name] = Child(spec.name, proc, log_path, log)
        return child

    def exited(self, skip: Iterable[str] = ()) -> Child | None:
        """The first child (not in ``skip``) that has exited, if any."""
        skip = set(skip)
        for child in self.children.values():
            if child.name not in skip and child.poll() is not None:
                return child
        return None

    def stop(self, names: Iterable[str]) -> None:
        """Stop these children together: SIGINT, SIGTERM after ``grace[0]`` s, SIGKILL after
        ``grace[1]`` s more; returns once all have exited."""
        alive = [c for n in names if (c := self.children.get(n)) is not None and c.poll() is None]
        steps = ((signal.SIGINT, self.grace[0]), (signal.SIGTERM, self.grace[1]),
                 (signal.SIGKILL, 5.0))  # fmt: skip
        for sig, timeout in steps:
            if not alive:
                return
            for c in alive:
                with contextlib.suppress(ProcessLookupError):
                    c.proc.send_signal(sig)
                if sig != signal.SIGINT:
                    c.stopped_by = signal.Signals(sig).name
            deadline = time.monotonic() + timeout
            while alive and time.monotonic() < deadline:
                time.sleep(0.02)
                alive = [c for c in alive if c.poll() is None]

    def close(self) -> None:
        """Stop every child still running (all together) and close the logs."""
        self.stop(list(self.children))
        for c in self.children.values():
            c.log.close()


class StopSignals:
    """SIGINT, SIGTERM, SIGHUP recorded (``signum``) instead of killing the launcher, while the
    context is entered; the previous handlers come back on exit."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

    def __init__(self) -> None:
        self.signum: int | None = None
        self._old: dict[int, Any] = {}

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        if self.signum is None:
            self.signum = signum

    def __bool__(self) -> bool:
        return self.signum is not None

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name if self.signum is not None else ""

    def __enter__(self) -> StopSignals:
        with contextlib.suppress(ValueError):  # not the main thread: signals stay as they are
            for sig in self.SIGNALS:
                self._old[sig] = signal.signal(sig, self._on_signal)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old.clear()
