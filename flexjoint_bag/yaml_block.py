"""A small YAML emitter in rosbag2/yaml-cpp block style (metadata.yaml, offered QoS)."""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from typing import Any

_PLAIN = re.compile(r"^[A-Za-z_/][A-Za-z0-9_./-]*$")
_RESERVED = {"true", "false", "yes", "no", "on", "off", "null", "y", "n"}


def _scalar(value: Any) -> str:
    if value is None:
        return "~"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    text = str(value)
    if _PLAIN.match(text) and text.lower() not in _RESERVED:
        return text
    return json.dumps(text)  # a JSON string is a valid YAML double-quoted scalar


def yaml_lines(obj: Any, indent: int) -> list[str]:
    """``obj`` (mappings, lists, scalars) as block-style YAML lines indented by ``indent``."""
    pad = " " * indent
    if isinstance(obj, Mapping):
        if not obj:
            return [pad + "{}"]
        lines: list[str] = []
        for key, value in obj.items():
            if isinstance(value, (Mapping, list)) and value:
                lines.append(f"{pad}{key}:")
                lines += yaml_lines(value, indent + 2)
            elif isinstance(value, list):
                lines.append(f"{pad}{key}: []")
            elif isinstance(value, Mapping):
                lines.append(f"{pad}{key}: {{}}")
            else:
                lines.append(f"{pad}{key}: {_scalar(value)}")
        return lines
    if isinstance(obj, list):
        lines = []
        for item in obj:
            sub = yaml_lines(item, indent + 2)
            sub[0] = f"{pad}- {sub[0][indent + 2 :]}"
            lines += sub
        return lines
    return [pad + _scalar(obj)]
