"""``flexjoint view BAG``: a bag served to the Foxglove app over its WebSocket protocol.

No ROS tools needed: ``foxglove-sdk``'s server (``ws://HOST:PORT``, default 127.0.0.1:8765)
advertises one channel per topic of the bag (CDR messages, the ``ros2msg`` schemas of our
vendored definitions) and plays the recorded bytes with their recorded timing (``--rate``
scales it, ``--loop`` starts again), broadcasting the bag's time, so that Foxglove's timeline
and 3D panel (``/arm_markers``, frame ``world``) follow the run. Playback starts when the first
client subscribes (``--no-wait``: at once); a client subscribing to a latched topic
(``robot_description``, ``task_phase``) gets its latest message at once, as from a
transient-local publisher. After the last message the server stays up ``--linger`` seconds
(default 1), still answering late subscribers of latched topics, so that clients receive what
was sent before it closes. SIGINT / SIGTERM stop it (exit status 0); a bag it cannot read is a
one-line error (exit status 2).
"""

from __future__ import annotations

import argparse
import queue
import signal
import threading
import time
from pathlib import Path
from typing import Any

from flexjoint_common import msgdefs
from flexjoint_common.schema import ConfigError

__all__ = ["add_arguments", "run", "serve_bag"]

_NS = 1_000_000_000
_TIME_PERIOD_NS = 50_000_000  # broadcast the bag's time every 50 ms of it
_POLL_S = 0.02  # while waiting: how often late subscribers are answered


class _Listener:
    """Subscriptions seen by the server (its thread) -> the playback loop."""

    def __init__(self) -> None:
        self.subscribed = threading.Event()
        self.new: queue.SimpleQueue[str] = queue.SimpleQueue()

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self.new.put(channel.topic)
        self.subscribed.set()

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        pass


def serve_bag(
    bag: Path, *, host: str = "127.0.0.1", port: int = 8765, rate: float = 1.0,
    loop: bool = False, wait: bool = True, linger: float = 1.0,
    stop: threading.Event | None = None, say: Any = print,
) -> int:  # fmt: skip
    """Serve ``bag`` until it has played (every loop, with ``loop``) or ``stop`` is set."""
    import foxglove
    from foxglove.websocket import Capability

    from flexjoint_bag import BagError, BagReader

    if not rate > 0:
        raise ConfigError("--rate", f"must be > 0, got {rate}")
    if not linger >= 0:
        raise ConfigError("--linger", f"must be >= 0, got {linger}")
    try:
        reader = BagReader(bag)
        if not reader.topics:
            raise ConfigError("BAG", f"{bag} holds no topic")
        ctx = foxglove.Context()
        channels = {}
        for topic, info in reader.topics.items():
            schema = foxglove.Schema(name=info.type, encoding="ros2msg",
                                     data=msgdefs.schema_text(info.type).encode())  # fmt: skip
            channels[topic] = foxglove.Channel(topic, schema=schema, message_encoding="cdr",
                                               context=ctx)  # fmt: skip
        latched = {t for t, info in reader.topics.items()
                   if info.qos is not None and info.qos.durability == "transient_local"}
    except (BagError, msgdefs.MsgDefError) as exc:
        raise ConfigError("BAG", str(exc)) from None
    listener = _Listener()
    stop = stop or threading.Event()
    server = foxglove.start_server(name="flexjoint", host=host, port=port, context=ctx,
                                   server_listener=listener, capabilities=[Capability.Time])
    say(f"foxglove: serving {bag} on ws://{host}:{server.port} (open it in the Foxglove app: "
        "Open connection, Foxglove WebSocket)", flush=True)  # fmt: skip
    last: dict[str, tuple[bytes, int]] = {}

    def answer_new_subscribers() -> None:
        while True:
            try:
                topic = listener.new.get_nowait()
            except queue.Empty:
                return
            if topic in last:
                channels[topic].log(last[topic][0], log_time=last[topic][1])

    def serve_until(deadline: float) -> None:
        """Answer late subscribers of latched topics until ``deadline`` (monotonic) or a stop."""
        while (delay := deadline - time.monotonic()) > 0 and not stop.is_set():
            answer_new_subscribers()
            time.sleep(min(delay, _POLL_S))
        answer_new_subscribers()

    try:
        if wait:
            say("foxglove: waiting for a client to subscribe", flush=True)
            while not listener.subscribed.wait(0.1):
                if stop.is_set():
                    return 0
        played = 0
        while not stop.is_set():
            start_wall, first, next_time = time.monotonic(), None, 0
            try:
                for m in reader.messages(raw=True):
                    if stop.is_set():
                        break
                    if first is None:
                        first = m.log_time_ns
                    serve_until(start_wall + (m.log_time_ns - first) / _NS / rate)
                    if m.topic in latched:
                        last[m.topic] = (bytes(m.msg), m.log_time_ns)
                    channels[m.topic].log(bytes(m.msg), log_time=m.log_time_ns)
                    played += 1
                    if m.log_time_ns >= next_time:
                        server.broadcast_time(m.log_time_ns)
                        next_time = m.log_time_ns + _TIME_PERIOD_NS
            except BagError as exc:
                raise ConfigError("BAG", str(exc)) from None
            if not loop:
                break
        serve_until(time.monotonic() + linger)
        say(f"foxglove: {played} messages served", flush=True)
        return 0
    finally:
        server.stop()


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", type=Path, help="bag directory to serve")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8765, help="port (default 8765; 0: any free)")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed (default 1)")
    p.add_argument("--loop", action="store_true", help="start again at the end")
    p.add_argument("--linger", type=float, default=1.0,
                   help="seconds the server stays up after the last message (default 1)")
    p.add_argument("--no-wait", dest="wait", action="store_false",
                   help="play at once, not when the first client subscribes")


def run(args: argparse.Namespace) -> int:
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return serve_bag(args.bag, host=args.host, port=args.port, rate=args.rate, loop=args.loop,
                     wait=args.wait, linger=args.linger, stop=stop,
                     say=lambda *a, **k: print(*a, **k))  # fmt: skip
