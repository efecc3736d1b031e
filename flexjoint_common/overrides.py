"""``--set KEY=VALUE`` overrides of a parameter file.

:func:`parse_items` reads ``a.b.c=VALUE`` items, :func:`set_dotted` applies them to a
``ros__parameters`` mapping, :func:`apply_overrides` writes a file with them (``--set``: both
sides see the change). Plant-only overrides of a run (``--plant-set``) are
:func:`flexjoint_control.headless.plant_overrides.plant_overrides`.
"""

from __future__ import annotations

import re
import tempfile
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml

from flexjoint_common.schema import ConfigError

__all__ = ["apply_overrides", "assign", "parse_items", "set_dotted"]


def parse_items(items: Iterable[str], option: str = "--set") -> dict[str, Any]:
    """``KEY=VALUE`` strings (VALUE is YAML) as a {dotted key: value} mapping, in order."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise ConfigError(option, f"expected KEY=VALUE, got '{item}'")
        try:
            out[key] = yaml.safe_load(raw)
        except yaml.YAMLError as exc:
            raise ConfigError(key, f"invalid YAML value '{raw}': {exc}") from None
    return out


def set_dotted(params: dict[str, Any], values: Mapping[str, Any]) -> dict[str, Any]:
    """``params`` (a ``ros__parameters`` mapping, changed in place) with each ``a.b.c`` (or list
    entry ``a.b.c[i]``) set (:func:`assign`)."""
    for key, value in values.items():
        assign(params, key, value)
    return params


def apply_overrides(path: Path, items: list[str]) -> Path:
    """A copy of the parameter file at ``path`` with each ``a.b.c=VALUE`` (or ``a.b.c[i]=VALUE``)
    applied (VALUE is YAML).

    The copy is validated like any file when loaded; unknown keys are refused there.
    """
    try:
        doc = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError("", f"cannot read {path}: {exc}") from None
    if not isinstance(doc, dict) or "/**" not in doc:
        raise ConfigError("", f"{path}: no '/**: ros__parameters:' entry")
    params = doc["/**"].setdefault("ros__parameters", {})
    set_dotted(params, parse_items(items))
    fd, tmp = tempfile.mkstemp(prefix="flexjoint_", suffix=".yaml")
    with open(fd, "w") as f:
        yaml.safe_dump(doc, f, sort_keys=False)
    return Path(tmp)


_KEY = re.compile(r"^(?P<path>[A-Za-z_]\w*(?:\.[A-Za-z_]\w*)*)(?:\[(?P<index>\d+)\])?$")


def assign(params: dict[str, Any], key: str, value: Any) -> None:
    """``params[a][b][c] = value`` for the key ``a.b.c`` (sections created as needed), or its
    entry i for ``a.b.c[i]`` (of a list already there)."""
    m = _KEY.match(key)
    if m is None:
        raise ConfigError(key, "not a parameter key (a.b.c or a.b.c[i])")
    parts = m["path"].split(".")
    node = params
    for part in parts[:-1]:
        nxt = node.setdefault(part, {})
        if not isinstance(nxt, dict):
            raise ConfigError(key, f"'{part}' is not a section")
        node = nxt
    if m["index"] is None:
        node[parts[-1]] = value
        return
    seq, i = node.get(parts[-1]), int(m["index"])
    if not isinstance(seq, list) or i >= len(seq):
        what = f"{len(seq)} entries" if isinstance(seq, list) else "not a list"
        raise ConfigError(key, f"no entry [{i}] (the value there is {what})")
    seq[i] = value
