"""Parameters shared by both sides of the contract: the arm and its unilateral constraints.

A configuration file is a ROS 2 parameter file (``/**: ros__parameters: {arm: ..., ...}``), read
the same way by the headless core and by the nodes. Each package owns its sections
(``flexjoint_sim.config``: integrator, simulator; ``flexjoint_control.config``: control, task,
supervisor); :func:`load_sections` validates the ones a caller asks for and refuses top-level keys
that belong to no package.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flexjoint_common.schema import ConfigError, build_section, param, read_param_file

__all__ = [
    "KNOWN_SECTIONS",
    "ArmParams",
    "ConstraintParams",
    "ConstraintSetParams",
    "InitialState",
    "build_sections",
    "default_config_path",
    "load_sections",
]

#: Every top-level section a flexjoint parameter file may hold, and the package that owns it.
KNOWN_SECTIONS: dict[str, str] = {
    "arm": "flexjoint_common",
    "constraints": "flexjoint_common",
    "integrator": "flexjoint_sim",
    "simulator": "flexjoint_sim",
    "sensor": "flexjoint_sim",
    "control": "flexjoint_control",
    "task": "flexjoint_control",
    "supervisor": "flexjoint_control",
    "run": "flexjoint_control",
    # ROS-level parameters any node may receive from a shared file
    "use_sim_time": "ros",
    "qos_reliability": "ros",
}


@dataclass(frozen=True, slots=True, kw_only=True)
class InitialState:
    """Initial link and motor state at t = 0 (NOTES, Section 7: q = θ = (1.5, −0.9), at rest)."""

    q: tuple[float, ...] = param(doc="link angles q(0)", unit="rad")
    theta: tuple[float, ...] = param(doc="motor angles θ(0)", unit="rad")
    dq: tuple[float, ...] | None = param(None, doc="link velocities (default 0)", unit="rad/s")
    dtheta: tuple[float, ...] | None = param(None, doc="motor velocities (default 0)", unit="rad/s")


@dataclass(frozen=True, slots=True, kw_only=True)
class ArmParams:
    """Planar elastic-joint arm, eq. (1): links q, motors θ, springs K(q − θ), motor inertias J."""

    joints: tuple[str, ...] = param(doc="joint names, base to tip", min_len=1)
    model: str = param("two_link", doc="closed-form model", choices=("two_link",))
    link_lengths: tuple[float, ...] = param(doc="link lengths l_i", unit="m", gt=0.0)
    link_masses: tuple[float, ...] = param(doc="link masses m_i", unit="kg", gt=0.0)
    link_inertias: tuple[float, ...] = param(
        doc="link inertias about their centres of mass I_i", unit="kg m^2", ge=0.0
    )
    link_com: tuple[float, ...] = param(
        doc="distance from joint i to the centre of mass of link i", unit="m", ge=0.0
    )
    motor_inertias: tuple[float, ...] = param(
        doc="motor inertias J_i (J diagonal)", unit="kg m^2", gt=0.0
    )
    stiffness: tuple[float, ...] = param(
        doc="joint stiffness K: n entries (diagonal) or n*n row-major (symmetric positive "
        "definite)",
        unit="N m/rad",
    )
    gravity: float = param(9.8, doc="gravitational acceleration along -y", unit="m/s^2", ge=0.0)
    torque_limit: tuple[float, ...] = param(doc="motor torque limits |U_i|", unit="N m", gt=0.0)
    initial: InitialState | None = param(None, doc="initial state at t = 0")

    @property
    def n(self) -> int:
        return len(self.joints)

    def validate(self, prefix: str) -> None:
        n = self.n
        if len(set(self.joints)) != n:
            raise ConfigError(
                f"{prefix}.joints", f"joint names must be unique, got {list(self.joints)}"
            )
        if self.model == "two_link" and n != 2:
            raise ConfigError(f"{prefix}.joints", f"model two_link has 2 joints, got {n}")
        for name in (
            "link_lengths",
            "link_masses",
            "link_inertias",
            "link_com",
            "motor_inertias",
            "torque_limit",
        ):
            _check_len(getattr(self, name), n, f"{prefix}.{name}")
        for i, (c, ell) in enumerate(zip(self.link_com, self.link_lengths, strict=True)):
            if c > ell:
                raise ConfigError(
                    f"{prefix}.link_com[{i}]", f"must be <= link length {ell:g}, got {c:g}"
                )
        k = self.stiffness
        key = f"{prefix}.stiffness"
        if len(k) == n:
            for i, ki in enumerate(k):
                if ki <= 0.0:
                    raise ConfigError(f"{key}[{i}]", f"must be > 0, got {ki:g}")
        elif len(k) == n * n:
            _check_spd(k, n, key)
        else:
            raise ConfigError(
                key, f"expected {n} (diagonal) or {n * n} (full) entries, got {len(k)}"
            )
        if self.initial is None:
            raise ConfigError(f"{prefix}.initial", "missing required key")
        ini = self.initial
        for name in ("q", "theta", "dq", "dtheta"):
            v = getattr(ini, name)
            if v is not None:
                _check_len(v, n, f"{prefix}.initial.{name}")

    def stiffness_matrix(self) -> tuple[tuple[float, ...], ...]:
        """K as an n × n tuple of rows."""
        n, k = self.n, self.stiffness
        if len(k) == n:
            return tuple(tuple(k[i] if i == j else 0.0 for j in range(n)) for i in range(n))
        return tuple(tuple(k[i * n + j] for j in range(n)) for i in range(n))


@dataclass(frozen=True, slots=True, kw_only=True)
class ConstraintParams:
    """Half-plane constraint on the tip: gap g = n·p_tip + offset ≥ 0, Newton restitution e."""

    name: str = param(doc="constraint name")
    normal: tuple[float, ...] = param(
        doc="unit normal n pointing into the admissible side", min_len=2, max_len=2
    )
    offset: float = param(doc="offset: g = n·p + offset", unit="m")
    restitution: float = param(0.0, doc="Newton restitution coefficient e", ge=0.0, le=1.0)

    def validate(self, prefix: str) -> None:
        norm = math.hypot(*self.normal)
        if abs(norm - 1.0) > 1e-6:
            raise ConfigError(f"{prefix}.normal", f"must be a unit vector, |n| = {norm:.6g}")


@dataclass(frozen=True, slots=True, kw_only=True)
class ConstraintSetParams:
    """Unilateral constraints on the tip, in the order of ``names`` (ros2_controllers style).

    ``constraints: {names: [floor, wall], floor: {normal: [0, 1], offset: 0}, ...}``
    """

    items: tuple[ConstraintParams, ...] = ()

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.items)

    @classmethod
    def from_params(cls, data: Any, key: str) -> ConstraintSetParams:
        if data is None:
            data = {}
        if not isinstance(data, Mapping):
            raise ConfigError(key, "expected a mapping with 'names' and one entry per name")
        names = data.get("names", [])
        if not isinstance(names, list) or not all(isinstance(s, str) for s in names):
            raise ConfigError(f"{key}.names", "expected a list of constraint names")
        if len(set(names)) != len(names):
            raise ConfigError(f"{key}.names", f"names must be unique, got {names}")
        for extra in data:
            if extra != "names" and extra not in names:
                raise ConfigError(f"{key}.{extra}", f"unknown key (not in {key}.names {names})")
        items = []
        for name in names:
            if name not in data:
                raise ConfigError(f"{key}.{name}", "missing entry for a name listed in names")
            entry = data[name]
            if not isinstance(entry, Mapping):
                raise ConfigError(
                    f"{key}.{name}", "expected a mapping (normal, offset, restitution)"
                )
            if "name" in entry:
                raise ConfigError(f"{key}.{name}.name", "unknown key (the name is the entry's key)")
            items.append(build_section(ConstraintParams, {"name": name, **entry}, f"{key}.{name}"))
        return cls(items=tuple(items))

    def to_params(self) -> dict[str, Any]:
        out: dict[str, Any] = {"names": list(self.names)}
        for c in self.items:
            out[c.name] = {
                "normal": list(c.normal),
                "offset": c.offset,
                "restitution": c.restitution,
            }
        return out


def _check_len(v: tuple[Any, ...], n: int, key: str) -> None:
    if len(v) != n:
        raise ConfigError(key, f"expected {n} entries (one per joint), got {len(v)}")


def _check_spd(k: tuple[float, ...], n: int, key: str) -> None:
    for i in range(n):
        for j in range(i + 1, n):
            if abs(k[i * n + j] - k[j * n + i]) > 1e-9 * max(1.0, abs(k[i * n + j])):
                raise ConfigError(key, f"must be symmetric, K[{i}][{j}] != K[{j}][{i}]")
    # Cholesky in plain Python: n is small
    a = [[k[i * n + j] for j in range(n)] for i in range(n)]
    for j in range(n):
        d = a[j][j] - sum(a[j][p] ** 2 for p in range(j))
        if d <= 0.0:
            raise ConfigError(key, "must be positive definite")
        a[j][j] = math.sqrt(d)
        for i in range(j + 1, n):
            a[i][j] = (a[i][j] - sum(a[i][p] * a[j][p] for p in range(j))) / a[j][j]


def load_sections(
    path: str | Path,
    sections: Mapping[str, type],
    node: str | None = None,
) -> dict[str, Any]:
    """Read ``path`` and build each requested section with its dataclass.

    Top-level keys that belong to no flexjoint package are refused; sections owned by another
    package are left to it (each node validates its own at start).
    """
    return build_sections(read_param_file(path, node), sections)


def build_sections(params: Mapping[str, Any], sections: Mapping[str, type]) -> dict[str, Any]:
    """Build each requested section from an already-read ``ros__parameters`` mapping.

    The same checks as :func:`load_sections` (which reads a file and calls this); nodes use it
    for the parameters ROS handed them (``--params-file`` merged with ``-p`` overrides).
    """
    for key in params:
        if key not in KNOWN_SECTIONS:
            known = ", ".join(sorted(KNOWN_SECTIONS))
            raise ConfigError(str(key), f"unknown section (known: {known})")
    out: dict[str, Any] = {}
    for name, cls in sections.items():
        builder = getattr(cls, "from_params", None)
        if builder is not None:
            out[name] = builder(params.get(name), name)
        else:
            out[name] = build_section(cls, params.get(name), name)
    return out


def default_config_path(name: str = "paper.yaml") -> Path:
    """Locate a configuration shipped with the package: checkout, pip prefix or ament prefix."""
    here = Path(__file__).resolve().parent
    candidates = [here.parent / "config" / name]  # a source checkout
    # an install prefix holding this module: <prefix>/lib/pythonX.Y/site-packages/flexjoint_common
    if len(here.parents) >= 4:
        candidates.append(here.parents[3] / "share" / "flexjoint" / "config" / name)
    try:  # a colcon / ros2 install found through the ament index
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory("flexjoint")) / "config" / name)
    except Exception:
        pass
    candidates.append(Path(sys.prefix) / "share" / "flexjoint" / "config" / name)
    for c in candidates:
        if c.is_file():
            return c
    raise ConfigError(
        "",
        f"cannot find the shipped configuration {name} (looked in "
        + ", ".join(str(c) for c in candidates)
        + ")",
    )
