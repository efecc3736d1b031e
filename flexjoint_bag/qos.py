"""QoS profiles as rosbag2 stores them (``offered_qos_profiles``, metadata version 9)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import yaml

from flexjoint_bag.errors import BagError
from flexjoint_bag.yaml_block import yaml_lines
from flexjoint_common import contract

# ---- QoS ----------------------------------------------------------------------------------------

# rmw enum values (what metadata version <= 8 stored) and their version-9 names
_HISTORY = ("system_default", "keep_last", "keep_all", "unknown")
_RELIABILITY = ("system_default", "reliable", "best_effort", "unknown", "best_available")
_DURABILITY = ("system_default", "transient_local", "volatile", "unknown", "best_available")
_INFINITE = {"sec": 9223372036, "nsec": 854775807}  # RMW_DURATION_INFINITE as rosbag2 writes it


@dataclass(frozen=True, slots=True)
class QosProfile:
    """An offered QoS profile, in rosbag2's metadata form (deadline, lifespan, liveliness lease
    infinite, liveliness automatic: what the contract's publishers offer)."""

    reliability: str = "reliable"  # reliable | best_effort
    durability: str = "volatile"  # volatile | transient_local
    history: str = "keep_last"  # keep_last | keep_all
    depth: int = 10

    def __post_init__(self) -> None:
        for name, allowed in (
            ("reliability", _RELIABILITY),
            ("durability", _DURABILITY),
            ("history", _HISTORY),
        ):
            if getattr(self, name) not in allowed:
                raise BagError(
                    f"QoS {name}: {getattr(self, name)!r} is not one of {', '.join(allowed)}"
                )
        if isinstance(self.depth, bool) or not isinstance(self.depth, int) or self.depth < 0:
            raise BagError(f"QoS depth: must be an int >= 0, got {self.depth!r}")
        if self.history == "keep_last" and self.depth == 0:
            raise BagError("QoS depth: keep_last needs a depth >= 1")

    def to_dict(self) -> dict[str, Any]:
        """The rosbag2 version-9 mapping (one entry of ``offered_qos_profiles``)."""
        return {
            "history": self.history,
            "depth": self.depth,
            "reliability": self.reliability,
            "durability": self.durability,
            "deadline": dict(_INFINITE),
            "lifespan": dict(_INFINITE),
            "liveliness": "automatic",
            "liveliness_lease_duration": dict(_INFINITE),
            "avoid_ros_namespace_conventions": False,
        }

    @classmethod
    def from_dict(cls, entry: Mapping[str, Any]) -> QosProfile:
        """Parse one ``offered_qos_profiles`` entry (version-9 names or version-8 integers)."""

        def pick(key: str, names: tuple[str, ...]) -> str:
            value = entry.get(key)
            if isinstance(value, int) and not isinstance(value, bool) and 0 <= value < len(names):
                return names[value]
            if isinstance(value, str) and value.lower() in names:
                return value.lower()
            raise BagError(f"offered_qos_profiles: invalid {key} {value!r}")

        if not isinstance(entry, Mapping):
            raise BagError(f"offered_qos_profiles: expected a mapping, got {entry!r}")
        depth = entry.get("depth", 0)
        if isinstance(depth, bool) or not isinstance(depth, int):
            raise BagError(f"offered_qos_profiles: invalid depth {depth!r}")
        return cls(
            reliability=pick("reliability", _RELIABILITY),
            durability=pick("durability", _DURABILITY),
            history=pick("history", _HISTORY),
            depth=max(depth, 1) if pick("history", _HISTORY) == "keep_last" else depth,
        )

    @staticmethod
    def dump_list(profiles: Sequence[QosProfile]) -> str:
        """The YAML string rosbag2 stores in the MCAP channel metadata ``offered_qos_profiles``."""
        return "\n".join(yaml_lines([p.to_dict() for p in profiles], 0)) if profiles else ""

    @staticmethod
    def parse_list(value: str | Sequence[Mapping[str, Any]] | None) -> tuple[QosProfile, ...]:
        """Profiles from a channel-metadata string or a metadata.yaml list."""
        if value is None or value == "":
            return ()
        if isinstance(value, str):
            try:
                value = yaml.safe_load(value)
            except yaml.YAMLError as exc:
                raise BagError(f"offered_qos_profiles: invalid YAML: {exc}") from None
        if not isinstance(value, list):
            raise BagError(f"offered_qos_profiles: expected a list, got {type(value).__name__}")
        return tuple(QosProfile.from_dict(entry) for entry in value)


def offered_qos(topic: str, reliability: str = contract.QOS_RELIABLE) -> QosProfile:
    """The profile the contract's publisher of ``topic`` offers, as the bag's metadata stores it
    (:data:`flexjoint_common.contract.TOPIC_QOS`: keep-last 10, volatile; ``task_phase``
    transient-local, depth 1). ``reliability`` follows the nodes' ``qos_reliability``."""
    durability, depth = contract.topic_qos(topic)
    return QosProfile(reliability, durability, "keep_last", depth)
