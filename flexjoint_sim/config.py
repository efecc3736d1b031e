"""Simulator sections of the parameter file: the integrator and the node's driver behaviour."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flexjoint_common.config import ArmParams, ConstraintSetParams, build_sections
from flexjoint_common.contract import ARM_DIAGNOSTIC_NAME, is_arm_status
from flexjoint_common.schema import ConfigError, param, read_param_file

__all__ = [
    "SIM_SECTIONS",
    "IntegratorParams",
    "SensorParams",
    "SimConfig",
    "SimulatorParams",
    "load_sim_config",
    "sim_config",
]


@dataclass(frozen=True, slots=True, kw_only=True)
class IntegratorParams:
    """Moreau–Jean time-stepping (Acary & Brogliato 2008, ch. 10)."""

    h: float = param(0.001, doc="time step h", unit="s", gt=0.0, le=0.1)
    theta_mj: float = param(0.5, doc="Moreau–Jean θ-method parameter", ge=0.5, le=1.0)
    activation_tolerance: float = param(
        1e-9,
        doc="a constraint enters the step's LCP when its predicted gap is <= this tolerance; "
        "positive, so that round-off at zero gap never skips a contact step",
        unit="m",
        gt=0.0,
        le=1e-3,
    )
    contact_tolerance: float = param(
        1e-6,
        doc="a constraint that carried a percussion in the previous step stays in the step's "
        "LCP while its gap is <= this tolerance (persistent contact); it leaves when the LCP "
        "gives no percussion",
        unit="m",
        gt=0.0,
        le=1e-3,
    )
    projection: bool = param(
        True,
        doc="project q onto the admissible set after each step (Moreau–Jean with direct "
        "projection): no persistent penetration, velocities and motors unchanged",
    )


@dataclass(frozen=True, slots=True, kw_only=True)
class SimulatorParams:
    """The simulator node: a driver honouring CONTRACT.md."""

    mode: str = param(
        "realtime",
        doc="wall-clock 1 kHz loop or command-driven lockstep",
        choices=("realtime", "lockstep"),
    )
    max_missed_commands: int = param(
        20, doc="consecutive missed deadlines before the latched brake fault", ge=1
    )
    lockstep_timeout: float = param(
        1.0, doc="lockstep: advance anyway after this long without the command", unit="s", gt=0.0
    )
    diagnostics_period: float = param(1.0, doc="diagnostics period", unit="s", gt=0.0, le=1.0)
    # behave like other hardware (flexjoint_sim.publication): sample rate, delay, jitter
    publish_every: int = param(
        1,
        doc="publish a sample after every N-th plant step: sample period N h (N = 2 with "
        "h = 1 ms: a 500 Hz arm); the command deadline and max_missed_commands count samples",
        ge=1,
        le=1000,
    )
    transport_delay: float = param(
        0.0,
        doc="each sample is published this long after it is taken (its stamp); deadlines run "
        "from the publication",
        unit="s",
        ge=0.0,
        le=1.0,
    )
    jitter: float = param(
        0.0,
        doc="random extra publication delay, uniform in [0, 2 jitter] (±jitter around a mean "
        "of transport_delay + jitter), seeded by jitter_seed",
        unit="s",
        ge=0.0,
        le=0.5,
    )
    jitter_seed: int = param(0, doc="seed of the jitter's random generator", ge=0)
    diagnostic_name: str = param(
        ARM_DIAGNOSTIC_NAME,
        doc="name of the arm's diagnostics status: 'arm' or diagnostic_updater's "
        "'<node name>: arm'",
    )

    def validate(self, prefix: str) -> None:
        if not is_arm_status(self.diagnostic_name):
            raise ConfigError(
                f"{prefix}.diagnostic_name",
                f"must be '{ARM_DIAGNOSTIC_NAME}' or end in ': {ARM_DIAGNOSTIC_NAME}' "
                f"(CONTRACT.md), got '{self.diagnostic_name}'",
            )


@dataclass(frozen=True, slots=True, kw_only=True)
class SensorParams:
    """How the arm differs from an ideal one between the physics and the contract: what a
    controller measures and what its command does (a real driver is never exact)."""

    encoder_bits: int = param(
        0,
        doc="encoder resolution in bits per turn for q and θ (positions published rounded to "
        "2π / 2^bits, the elastic torque K(θ − q) from them; velocities exact); 0: exact",
        ge=0, le=52,
    )
    torque_noise: float = param(
        0.0, doc="standard deviation of Gaussian noise added to each applied motor torque",
        unit="N m", ge=0.0,
    )
    noise_seed: int = param(0, doc="seed of the torque noise (runs are reproducible)", ge=0)
    delay_samples: int = param(
        0,
        doc="whole samples between a measurement and its command: the command computed from "
        "sample k acts over step k + d -> k + d + 1 (brakes on before the first one arrives)",
        ge=0, le=1000,
    )

    @property
    def ideal(self) -> bool:
        return (self.encoder_bits == 0 and self.torque_noise == 0.0
                and self.delay_samples == 0)  # fmt: skip


@dataclass(frozen=True, slots=True, kw_only=True)
class SimConfig:
    """What the plant needs: the arm, its constraints, the integrator and the driver behaviour."""

    arm: ArmParams
    constraints: ConstraintSetParams
    integrator: IntegratorParams
    simulator: SimulatorParams
    sensor: SensorParams = SensorParams()


SIM_SECTIONS = {
    "arm": ArmParams,
    "constraints": ConstraintSetParams,
    "integrator": IntegratorParams,
    "simulator": SimulatorParams,
    "sensor": SensorParams,
}


def load_sim_config(path: str | Path, node: str | None = None) -> SimConfig:
    """Read and validate the simulator's sections of a parameter file."""
    return sim_config(read_param_file(path, node))


def sim_config(params: Mapping[str, Any]) -> SimConfig:
    """The same from an already-read ``ros__parameters`` mapping."""
    return SimConfig(**build_sections(params, SIM_SECTIONS))
