"""``--set KEY=VALUE`` overrides of a parameter file (written to a temporary copy)."""

from __future__ import annotations

import tempfile
from pathlib import Path

import yaml

from flexjoint_common.schema import ConfigError

__all__ = ["apply_overrides"]


def apply_overrides(path: Path, items: list[str]) -> Path:
    """A copy of the parameter file at ``path`` with each ``a.b.c=VALUE`` applied (VALUE is YAML).

    The copy is validated like any file when loaded; unknown keys are refused there.
    """
    try:
        doc = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError("", f"cannot read {path}: {exc}") from None
    if not isinstance(doc, dict) or "/**" not in doc:
        raise ConfigError("", f"{path}: no '/**: ros__parameters:' entry")
    params = doc["/**"].setdefault("ros__parameters", {})
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise ConfigError("--set", f"expected KEY=VALUE, got '{item}'")
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError as exc:
            raise ConfigError(key, f"invalid YAML value '{raw}': {exc}") from None
        node = params
        parts = key.split(".")
        for part in parts[:-1]:
            nxt = node.setdefault(part, {})
            if not isinstance(nxt, dict):
                raise ConfigError(key, f"'{part}' is not a section")
            node = nxt
        node[parts[-1]] = value
    fd, tmp = tempfile.mkstemp(prefix="flexjoint_", suffix=".yaml")
    with open(fd, "w") as f:
        yaml.safe_dump(doc, f, sort_keys=False)
    return Path(tmp)
