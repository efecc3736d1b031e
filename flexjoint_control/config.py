"""Controller and task sections of the parameter file (gains and design constants of §3–5, 7).

Every gain and design constant lives here, validated on load; nothing is buried in code.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flexjoint_common.config import ArmParams, ConstraintSetParams, build_sections
from flexjoint_common.schema import ConfigError, param, read_param_file

__all__ = [
    "CircleParams",
    "ControlConfig",
    "ControlParams",
    "DetectionParams",
    "TaskParams",
    "control_config",
    "load_control_config",
]


@dataclass(frozen=True, slots=True, kw_only=True)
class ControlParams:
    """Gains of the switching controller (4)–(5) and of the rigid baseline (§7.1)."""

    law: str = param(
        "flexible",
        doc="flexible: (4)-(5); rigid: Slotine-Li, U = U_r",
        choices=("flexible", "rigid"),
    )
    gamma_1: float = param(10.0, doc="γ₁ of (5), (6)", gt=0.0)
    gamma_2: float = param(1.0, doc="γ₂ of s₁ = q̃̇ + γ₂q̃, (6)", unit="1/s", gt=0.0)
    K_f: float = param(0.5, doc="force-feedback gain K_f of (5)", gt=0.0)
    nu_p: tuple[float, ...] = param(
        doc="desired contact force ν_p > 0 of (12) per constraint, in constraints.names order",
        unit="N",
        gt=0.0,
    )
    V_rise_limit: float = param(
        50.0,
        doc="V (6) risen by more than this above its value at the task's first sample, in the "
        "controller node (a divergence: V is non-increasing but for small switching jumps): "
        "V_rise_action (0: no limit)",
        ge=0.0,
    )
    V_rise_action: str = param(
        "stop",
        doc="stop: stop commanding the task (the arm latches its fault and brakes after "
        "max_missed_commands periods; the supervisor ends the task); report: log, count, go on",
        choices=("stop", "report"),
    )


@dataclass(frozen=True, slots=True, kw_only=True)
class CircleParams:
    """Unconstrained nominal q^nc: a circle of the tip (NOTES 1)."""

    center: tuple[float, ...] = param(doc="centre", unit="m", min_len=2, max_len=2)
    radius: float = param(doc="radius", unit="m", gt=0.0)
    period: float = param(doc="period of one round", unit="s", gt=0.0)
    phase0: float = param(doc="polar angle of the tip at t = 0, from +x", unit="rad")
    ccw: bool = param(True, doc="counter-clockwise")


@dataclass(frozen=True, slots=True, kw_only=True)
class DetectionParams:
    """State-based detection of the transition instants (NOTES 9)."""

    impact_gap: float = param(
        1e-6, doc="first impact t₀: gap <= this with ġ >= -impact_velocity, or λ > impact_force",
        unit="m", gt=0.0,
    )
    impact_velocity: float = param(
        1e-3, doc="first impact t₀ by the gap: ġ >= -this (the percussion applied, not a sample "
        "at the boundary still approaching it)", unit="m/s", gt=0.0,
    )
    impact_force: float = param(1e-6, doc="first impact t₀: λ above this", unit="N", ge=0.0)
    settle_gap: float = param(
        1e-6, doc="t_f: gap <= this (a penetration is settled)", unit="m", gt=0.0
    )
    settle_velocity: float = param(1e-4, doc="t_f: |ġ| <= this", unit="m/s", gt=0.0)
    settle_dwell: float = param(
        0.02, doc="t_f: conditions held this long, from the sample after the last percussion",
        unit="s", ge=0.0,
    )
    settle_force_ratio: float = param(
        0.7,
        doc="t_f: over the dwell each λ_i of B' stays >= this fraction of its maximum (a force "
        "still swinging with the motor-spring transient restarts the dwell); 0: λ > "
        "impact_force only",
        ge=0.0, lt=1.0,
    )
    release_force: float = param(
        0.05, doc="t_d: measured λ_h below this once the ramp (18) has ended", unit="N", ge=0.0
    )


@dataclass(frozen=True, slots=True, kw_only=True)
class TaskParams:
    """The task of §7: a nominal circle, impacts onto the constraints, sliding, detachments."""

    circle: CircleParams
    nu: float = param(10.0, doc="ν of (7)-(8): approach target −ν V^{1/2}(τ₀) (NOTES 2)", gt=0.0)
    nu_1: float = param(0.1, doc="ν₁ of (10): τ₀ when the nominal gap equals ν₁", unit="m", gt=0.0)
    approach_duration: float = param(
        0.5, doc="τ₁ − τ₀ of (7): length of the approach blend", unit="s", gt=0.0
    )
    max_approach_depth: float = param(
        0.05, doc="cap on ν V^{1/2}(τ₀) (safety on the first round)", unit="m", gt=0.0
    )
    slide_duration: float = param(
        0.3, doc="C³ blend from the rest point to the projected nominal after t_f", unit="s", gt=0.0
    )
    ramp_duration: float = param(
        0.3,
        doc="force ramp of (18): λ_h from ν_h to 0 over this time (C₁ = ν_h / it)",
        unit="s",
        gt=0.0,
    )
    C_2: float | None = param(
        None,
        doc="force kept on the remaining constraints during (18) (default ν_p)",
        unit="N",
    )
    takeoff_duration: float = param(0.3, doc="ε of (19): take-off blend length", unit="s", gt=0.0)
    takeoff_acceleration: float = param(
        0.5, doc="a of (19): initial normal acceleration of the take-off", unit="m/s^2", gt=0.0
    )
    transition_timeout: float = param(
        2.0,
        doc="bound on the length of I_k = [τ₀, t_f] (Prop. 1 (a)); at the bound the "
        "transition_fallback applies",
        unit="s", gt=0.0,
    )
    transition_fallback: str = param(
        "constrained",
        doc="at the bound, an impact phase is closed as a plastic impact and the constrained "
        "law takes over (constrained: run status 'timeout'), or the task stops (abort: "
        "'stuck'); an approach without impact always stops",
        choices=("constrained", "abort"),
    )
    detection: DetectionParams = param(DetectionParams(), doc="transition detection thresholds")

    def validate(self, prefix: str) -> None:
        if self.C_2 is not None and self.C_2 <= 0.0:
            raise ConfigError(f"{prefix}.C_2", f"must be > 0, got {self.C_2:g}")
        c = self.circle
        if not math.isfinite(c.phase0):
            raise ConfigError(f"{prefix}.circle.phase0", "must be finite")


@dataclass(frozen=True, slots=True, kw_only=True)
class ControlConfig:
    """What the controller and the supervisor need: the arm model, constraints, gains, task."""

    arm: ArmParams
    constraints: ConstraintSetParams
    control: ControlParams
    task: TaskParams

    def validate(self) -> None:
        m = len(self.constraints.items)
        if len(self.control.nu_p) != m:
            raise ConfigError(
                "control.nu_p",
                f"expected {m} entries (one per constraint in constraints.names), "
                f"got {len(self.control.nu_p)}",
            )


CONTROL_SECTIONS = {
    "arm": ArmParams,
    "constraints": ConstraintSetParams,
    "control": ControlParams,
    "task": TaskParams,
}


def load_control_config(path: str | Path, node: str | None = None) -> ControlConfig:
    """Read and validate the controller's and supervisor's sections of a parameter file."""
    return control_config(read_param_file(path, node))


def control_config(params: Mapping[str, Any]) -> ControlConfig:
    """The same from an already-read ``ros__parameters`` mapping."""
    cfg = ControlConfig(**build_sections(params, CONTROL_SECTIONS))
    cfg.validate()
    return cfg
