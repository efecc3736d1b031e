"""SIGINT / SIGTERM for the nodes: a stop request their spin loop polls.

rclpy's own handlers shut the context down from the signal, possibly while a callback is
publishing; that publish then raises ("publisher's context is invalid") and the node dies with a
traceback instead of closing cleanly (the supervisor must finalize its bag). The nodes therefore
initialise rclpy without its handlers (:func:`init_ros`) and install these, which only record
the request: the spin loop ends between callbacks, the node closes, then rclpy shuts down.
While a node is being built (:meth:`StopRequest.interrupting`: seconds on a loaded machine, the
task plan and the compiled kernels), a signal also raises KeyboardInterrupt, so that a node
stopped during its start-up ends at once too; one that owns something to finalize from some
point of its construction on (the recorder's bag) calls :meth:`StopRequest.defer` there.
"""

from __future__ import annotations

import contextlib
import faulthandler
import signal
from collections.abc import Iterator, Sequence
from types import FrameType

__all__ = ["STOP", "TEARDOWN_GRACE", "StopRequest", "bound_teardown", "init_ros"]

#: seconds a node's process may take to exit once the node has closed (its files finalized):
#: a normal teardown takes 0.1-1 s, a loaded machine's too; bring-up's own escalation (SIGKILL
#: 3 s after its SIGTERM) comes first for its children, this bounds a node run on its own
TEARDOWN_GRACE = 5.0


class StopRequest:
    """Set by SIGINT or SIGTERM; ``bool(STOP)`` is True once a stop was asked for."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._interrupt = False

    def install(self) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._on_signal)

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        self.signum = signum
        if self._interrupt:
            self._interrupt = False
            raise KeyboardInterrupt

    @contextlib.contextmanager
    def interrupting(self) -> Iterator[None]:
        """Inside (a node's construction), SIGINT / SIGTERM raise KeyboardInterrupt as well,
        until :meth:`defer`; at once if a stop was already asked for."""
        if self:
            raise KeyboardInterrupt
        self._interrupt = True
        try:
            yield
        finally:
            self._interrupt = False

    def defer(self) -> None:
        """From now on signals only record the request (something must be finalized)."""
        self._interrupt = False

    def __bool__(self) -> bool:
        return self.signum is not None


#: The process's stop request (one per process, as signals are).
STOP = StopRequest()


def init_ros(args: Sequence[str] | None) -> None:
    """``rclpy.init`` without rclpy's signal handlers, and :data:`STOP` installed instead."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from flexjoint_common.ros.env import apply_defaults

    apply_defaults()  # before rclpy starts the middleware (ros_env)
    rclpy.init(args=list(args) if args is not None else None,
               signal_handler_options=SignalHandlerOptions.NO)  # fmt: skip
    STOP.install()


def bound_teardown(grace: float = TEARDOWN_GRACE) -> None:
    """From now on the process ends within ``grace`` seconds. Call it once the node has closed
    (its bag, its files finalized): what is left is the middleware's teardown (destroy_node,
    rclpy's shutdown, the DDS participant at the interpreter's exit), which can deadlock in C
    with the GIL held, where no Python code runs. faulthandler's watchdog thread needs no GIL:
    at the deadline it writes every thread's stack to stderr (the node's log: what hung) and
    ends the process with exit status 1."""
    faulthandler.dump_traceback_later(grace, exit=True)
