"""Test helper: the arm's diagnostics as a recorded bag holds them."""

from __future__ import annotations

from typing import Any


def arm_statuses(reader: Any) -> list[tuple[int, dict[str, str]]]:
    """(publish time [ns], key/values) of every ``arm`` status in the bag's ``diagnostics``."""
    out = []
    for m in reader.messages(["diagnostics"]):
        for st in m.msg.status:
            if st.name == "arm":
                out.append((m.publish_time_ns, {kv.key: kv.value for kv in st.values}))
    return out
