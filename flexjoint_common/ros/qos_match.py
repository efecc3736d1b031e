"""Endpoints whose QoS can never match ours: why another driver's topics stay silent.

rclpy reports an incompatible QoS through event handlers, which no node has (:mod:`.events`:
the ``take_event`` deadlock); the graph API says the same without them. A DDS writer and reader
never match when the writer offers less than the reader requests: best-effort against reliable,
or volatile against transient-local (durability). A driver that publishes its states
best-effort (the sensor-data profile, common on hardware) then looks like "waiting for the arm";
:func:`mismatches` names it, and the nodes log it (:class:`MismatchReport`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

__all__ = ["CHECK_PERIOD_NS", "MismatchReport", "incompatibility", "mismatches"]

CHECK_PERIOD_NS = 2_000_000_000  # between two looks at the graph (while a node waits for the arm)

def incompatibility(offered: QoSProfile, requested: QoSProfile) -> str:
    """Why a writer offering ``offered`` never matches a reader requesting ``requested`` ("":
    they may match)."""
    why = []
    if (offered.reliability == ReliabilityPolicy.BEST_EFFORT
            and requested.reliability == ReliabilityPolicy.RELIABLE):  # fmt: skip
        why.append("reliability best_effort offered, reliable requested")
    if (offered.durability == DurabilityPolicy.VOLATILE
            and requested.durability == DurabilityPolicy.TRANSIENT_LOCAL):  # fmt: skip
        why.append("durability volatile offered, transient_local requested")
    return "; ".join(why)


def mismatches(node: Any, topic: str, ours: QoSProfile, *, we_publish: bool) -> list[str]:
    """One line per endpoint of the other side of ``topic`` (the subscriptions if
    ``we_publish``, else the publishers) that can never match ``ours``."""
    resolved = node.resolve_topic_name(topic)
    infos = (node.get_subscriptions_info_by_topic(resolved) if we_publish
             else node.get_publishers_info_by_topic(resolved))  # fmt: skip
    out = []
    for info in infos:
        theirs = info.qos_profile
        why = incompatibility(ours, theirs) if we_publish else incompatibility(theirs, ours)
        if why:
            who = f"{info.node_namespace.rstrip('/')}/{info.node_name}"
            side = "subscription" if we_publish else "publisher"
            out.append(f"{resolved}: the {side} of {who} never matches this node's ({why}); "
                       "set qos_reliability to the arm's (CONTRACT.md)")  # fmt: skip
    return out


class MismatchReport:
    """Checks ``endpoints`` (topic, our QoS, we_publish) every ``period_ns`` while ``active``
    and warns once per distinct mismatch through ``warn``."""

    def __init__(
        self, endpoints: Iterable[tuple[str, QoSProfile, bool]], warn: Callable[[str], None],
        period_ns: int = CHECK_PERIOD_NS,
    ) -> None:  # fmt: skip
        self.endpoints = list(endpoints)
        self.warn = warn
        self.period_ns = int(period_ns)
        self.reported: set[str] = set()
        self._next = 0

    def check(self, node: Any, now_ns: int) -> None:
        if now_ns < self._next:
            return
        self._next = now_ns + self.period_ns
        for topic, qos, we_publish in self.endpoints:
            for line in mismatches(node, topic, qos, we_publish=we_publish):
                if line not in self.reported:
                    self.reported.add(line)
                    self.warn(line)
