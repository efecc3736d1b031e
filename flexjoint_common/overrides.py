"""``--set KEY=VALUE`` overrides of a parameter file, and plant-only overrides of a run.

:func:`set_dotted` applies ``a.b.c=VALUE`` items to a ``ros__parameters`` mapping;
:func:`apply_overrides` writes a file with them (``--set``: both sides see the change);
:func:`plant_overrides` changes only the plant's sections of a loaded :class:`RunConfig`
(``--plant-set``: the controller keeps its model), validated like a file.
"""

from __future__ import annotations

import dataclasses
import tempfile
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml

from flexjoint_common.config import build_sections, read_param_file
from flexjoint_common.schema import ConfigError

__all__ = ["PLANT_SECTIONS", "apply_overrides", "parse_items", "plant_overrides", "set_dotted"]

#: Sections an override of the plant alone may change (flexjoint_sim.config.SIM_SECTIONS).
PLANT_SECTIONS = ("arm", "constraints", "integrator", "simulator", "sensor")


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
    """``params`` (a ``ros__parameters`` mapping, changed in place) with each ``a.b.c`` set."""
    for key, value in values.items():
        node = params
        parts = key.split(".")
        for part in parts[:-1]:
            nxt = node.setdefault(part, {})
            if not isinstance(nxt, dict):
                raise ConfigError(key, f"'{part}' is not a section")
            node = nxt
        node[parts[-1]] = value
    return params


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
    set_dotted(params, parse_items(items))
    fd, tmp = tempfile.mkstemp(prefix="flexjoint_", suffix=".yaml")
    with open(fd, "w") as f:
        yaml.safe_dump(doc, f, sort_keys=False)
    return Path(tmp)


def plant_overrides(cfg: Any, values: Mapping[str, Any] | Iterable[str]) -> Any:
    """``cfg`` (a :class:`~.runner.RunConfig`) with the plant alone changed: each dotted key of
    ``values`` (a mapping, or ``KEY=VALUE`` strings) set in the plant's sections of its
    parameter file, those sections validated again; the controller's model, gains and task
    (``cfg.control``, ``cfg.plan``) are untouched. Keys outside :data:`PLANT_SECTIONS` are
    refused (they are not the plant's: use ``--set``). No override: ``cfg`` itself.

    E.g. ``plant_overrides(cfg, {"arm.link_masses": [1.1, 1.1], "sensor.delay_samples": 1})``.
    """
    from flexjoint_sim.config import SIM_SECTIONS, SimConfig

    if not isinstance(values, Mapping):
        values = parse_items(values, "--plant-set")
    if not values:
        return cfg
    for key in values:
        if key.split(".")[0] not in PLANT_SECTIONS:
            raise ConfigError(f"--plant-set {key}", "not a plant key (sections: "
                              f"{', '.join(PLANT_SECTIONS)}); --set changes both sides")
    if cfg.path is None:
        raise ConfigError("--plant-set", "the run's configuration has no parameter file")
    params = read_param_file(cfg.path)
    set_dotted(params, dict(cfg.plant_set))  # earlier plant overrides, then these
    set_dotted(params, values)
    sim = SimConfig(**build_sections(params, SIM_SECTIONS))
    if sim.arm.joints != cfg.control.arm.joints:
        raise ConfigError("--plant-set arm.joints", "the plant must keep the controller's joints")
    if sim.constraints.names != cfg.control.constraints.names:
        raise ConfigError("--plant-set constraints", "the plant must keep the constraint names")
    return dataclasses.replace(cfg, sim=sim, plant_set=(*cfg.plant_set, *values.items()))
