"""Plant-only overrides of a run: the plant is not the controller's model (issue 12).

:func:`plant_overrides` is the one place that changes the plant of a :class:`~.runner.RunConfig`
and nothing else: ``flexjoint run --plant-set KEY=VALUE`` calls it, a sweep or a study calls it
with a mapping. The controller's model, gains and task (``cfg.control``, ``cfg.plan``) are
untouched; the changed sections are validated as a file's are.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping
from typing import Any

from flexjoint_common.config import build_sections, read_param_file
from flexjoint_common.overrides import parse_items, set_dotted
from flexjoint_common.schema import ConfigError
from flexjoint_sim.config import SIM_SECTIONS, SimConfig

__all__ = ["PLANT_SECTIONS", "plant_overrides"]

#: Sections an override of the plant alone may change (flexjoint_sim.config.SIM_SECTIONS).
PLANT_SECTIONS = tuple(SIM_SECTIONS)


def plant_overrides(cfg: Any, values: Mapping[str, Any] | Iterable[str]) -> Any:
    """``cfg`` (a :class:`~.runner.RunConfig`) with the plant alone changed: each dotted key of
    ``values`` (a mapping, or ``KEY=VALUE`` strings) set in the plant's sections of its
    parameter file, those sections validated again; the controller's model, gains and task
    (``cfg.control``, ``cfg.plan``) are untouched. Keys outside :data:`PLANT_SECTIONS` are
    refused (they are not the plant's: use ``--set``). No override: ``cfg`` itself.

    E.g. ``plant_overrides(cfg, {"arm.link_masses": [1.1, 1.1], "sensor.delay_samples": 1})``.
    """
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
