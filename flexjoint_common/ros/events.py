"""QoS events without the events executor: none by default, polled where a node needs one.

rclpy gives every publisher and subscription default QoS event handlers (incompatible QoS,
incompatible type), and the supervisor asked for message-lost ones. Handed to the
``EventsExecutor``, a handler has its rmw callback armed (``rmw_event_set_callback``): Fast DDS
then calls rmw_fastrtps's listener (e.g. ``on_sample_lost``) from its receive thread with the
DataReader's mutex held, and that listener takes the rmw event mutex; the executor's
``take_event`` takes the event mutex first, then the DataReader's (``get_sample_lost_status``,
when the status it was notified of is already taken: a burst of losses). An AB-BA deadlock
(fixed upstream in ros2/rmw_fastrtps pull request 890, after the pinned Jazzy release): the
executor thread blocks inside ``EventHandler.take_data`` holding the GIL, so the node's Python
signal handlers never run and SIGINT / SIGTERM are ignored until SIGKILL.

So no node creates an event handler it does not poll itself: publishers and subscriptions are
created with :func:`pub_events` / :func:`sub_events` (no default handlers), the handlers
``Node.__init__`` gave ``/parameter_events`` are dropped (:func:`drop_event_handlers`), and a
node that wants the message-lost counts (the recorder) reads them through an
:class:`EventPoller`: a plain wait set of its own, polled between callbacks. A polled event never
arms the rmw callback, so Fast DDS never calls the listener for it, and ``take_event`` only runs
for a status the wait set found changed.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterable
from typing import Any

from rclpy.event_handler import EventHandler, PublisherEventCallbacks, SubscriptionEventCallbacks

__all__ = ["EventPoller", "drop_event_handlers", "pub_events", "sub_events"]


def sub_events(**callbacks: Callable[[Any], None]) -> SubscriptionEventCallbacks:
    """``event_callbacks`` of a subscription: only ``callbacks``, no default handlers."""
    return SubscriptionEventCallbacks(use_default_callbacks=False, **callbacks)


def pub_events() -> PublisherEventCallbacks:
    """``event_callbacks`` of a publisher: no event handler at all."""
    return PublisherEventCallbacks(use_default_callbacks=False)


def _take_handlers(node: Any, entities: Iterable[Any]) -> list[EventHandler]:
    """The event handlers of ``entities`` (publishers, subscriptions of ``node``), taken out of
    the node and the entities (so that neither an executor nor ``destroy_node`` sees them)."""
    handlers: list[EventHandler] = []
    for entity in entities:
        for h in entity.event_handlers:
            node.remove_waitable(h)
            handlers.append(h)
        entity.event_handlers = []
    return handlers


def drop_event_handlers(node: Any) -> int:
    """Destroy every QoS event handler of ``node``'s publishers and subscriptions (call it
    before an executor sees the node: e.g. the defaults ``Node.__init__`` gave
    ``/parameter_events``); how many."""
    handlers = _take_handlers(node, [*node.publishers, *node.subscriptions])
    for h in handlers:
        h.destroy()
    return len(handlers)


class EventPoller:
    """The QoS event handlers of ``entities`` (publishers, subscriptions of ``node``), taken out
    of the node (no executor arms them) and polled: :meth:`poll` waits on them with a zero
    timeout and runs the callbacks of those that are ready; :meth:`destroy` when done."""

    def __init__(self, node: Any, entities: Iterable[Any]) -> None:
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

        self._handlers = _take_handlers(node, entities)
        self._context = node.context
        with self._context.handle:
            self._wait_set = _rclpy.WaitSet(0, 0, 0, 0, 0, len(self._handlers),
                                            self._context.handle)  # fmt: skip

    def poll(self) -> int:
        """Run the callbacks of the ready events; how many ran."""
        if not self._handlers or not self._context.ok():
            return 0
        ran = 0
        ws = self._wait_set
        with contextlib.ExitStack() as stack:
            for h in self._handlers:
                stack.enter_context(h)
            ws.clear_entities()
            for h in self._handlers:
                h.add_to_wait_set(ws)
            ws.wait(0)
            for h in self._handlers:
                if h.is_ready(ws):
                    data = h.take_data()
                    if data is not None:
                        h.callback(data)
                        ran += 1
        return ran

    def destroy(self) -> None:
        for h in self._handlers:
            h.destroy()
        self._handlers = []
