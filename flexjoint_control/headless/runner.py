"""Headless runner: plant + controller + phase logic wired directly, no middleware.

The loop is the lockstep semantics of the ROS graph: the command computed from sample k acts over
step k → k+1 (zero-order hold), after the arm's saturation. Deterministic: the same configuration
gives identical values.
"""

from __future__ import annotations

import copy
import math
import sys
import time
from collections import deque
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flexjoint_common import contract, jit
from flexjoint_common.constraints import HalfPlaneSet
from flexjoint_common.model import build_model
from flexjoint_common.sample import Sample
from flexjoint_common.schema import read_param_file
from flexjoint_control.config import ControlConfig, control_config
from flexjoint_control.headless import compiled_loop
from flexjoint_control.law.controllers import LAWS, FlexibleController, RigidController
from flexjoint_control.law.signals import PHASE_INDEX
from flexjoint_control.task.phase_machine import CycleRecord, DetachRecord, PhaseMachine, PhaseState
from flexjoint_control.task.plan import TaskPlan
from flexjoint_sim.config import SimConfig, sim_config
from flexjoint_sim.plant import Plant
from flexjoint_sim.state import PlantState

__all__ = [
    "RunConfig",
    "RunResult",
    "build_loop",
    "check_params",
    "load_run_config",
    "plan_inputs",
    "run_config",
    "simulate",
    "trace",
]

Array = NDArray[np.float64]
PHASES = contract.PHASES  # the names of the phase column's indices


@dataclass(frozen=True, slots=True)
class RunConfig:
    """Everything a headless run needs: the plant's and the controller's sections."""

    sim: SimConfig
    control: ControlConfig
    path: Path | None = None
    #: the task plan checked on load (reused by the loop: building one costs ~60 ms)
    plan: TaskPlan | None = field(default=None, compare=False, repr=False)
    #: the plant-only overrides applied to ``sim`` (:func:`.plant_overrides.plant_overrides`)
    plant_set: tuple[tuple[str, Any], ...] = ()


def load_run_config(path: str | Path) -> RunConfig:
    """Load and validate every section of a parameter file, and that its task is feasible."""
    return run_config(read_param_file(path), path=Path(path))


def run_config(
    params: Mapping[str, Any], plan: TaskPlan | None = None, path: Path | None = None
) -> RunConfig:
    """The same from already-read ``ros__parameters``; ``plan``: a plan of equal arm,
    constraints and task sections (:func:`plan_inputs`), reused (one costs ~40 ms)."""
    control = control_config(params)
    sim = sim_config(params)
    if plan is None or plan_inputs(plan.source) != plan_inputs(control):
        plan = TaskPlan.from_config(control)
    else:
        plan = copy.copy(plan)
        plan.source = control
    return RunConfig(sim, control, path, plan)


def check_params(params: Mapping[str, Any]) -> None:
    """Validate the sections of :func:`run_config` (ConfigError naming the key), no plan built."""
    control_config(params)
    sim_config(params)


def plan_inputs(control: ControlConfig | None) -> tuple | None:
    """What a :class:`.task.TaskPlan` is built from (arm, constraints, task sections)."""
    return None if control is None else (control.arm, control.constraints, control.task)


@dataclass
class RunResult:
    """Arrays per sample (index k at t_k = k h), event records, counters, status."""

    t: Array
    q: Array
    dq: Array
    theta: Array
    dtheta: Array
    U: Array  # applied over the step that ends at sample k (motor_states.effort)
    U_cmd: Array  # commanded from sample k
    V: Array
    gap: Array
    dgap: Array
    lambda_: Array
    lambda_d: Array
    tip: Array
    p_d: Array
    p_nc: Array
    phase: Array  # index into PHASES
    cycles: list[CycleRecord]
    detaches: list[DetachRecord]
    transitions: list[PhaseState]
    counters: dict[str, int] = field(default_factory=dict)
    #: ok; timeout (a t_f forced at the bound on I_k, the task went on); stuck (the task stopped
    #: in a phase it could not leave); error (non-finite command)
    status: str = "ok"
    message: str = ""
    wall_time: float = 0.0


class Loop:
    """The wired blocks: plant, controller (its own model), phase machine."""

    def __init__(self, cfg: RunConfig, law: str | None = None) -> None:
        self.cfg = cfg
        self.plant = Plant.from_config(cfg.sim)
        cc = cfg.control
        model = build_model(cc.arm)  # the controller's own model (MuJoCo/Pinocchio data split)
        constraints = HalfPlaneSet.from_params(cc.constraints)
        self.controller = LAWS[law or cc.control.law](model, constraints, cc.control)
        plan = cfg.plan
        if plan is None or plan.source is not cc:
            plan = TaskPlan.from_config(cc, model)
        self.plan = plan
        self.machine = PhaseMachine(self.plan, cc.task, cc.control)
        self.limit_f = tuple(float(x) for x in cc.arm.torque_limit)
        self.limit = np.array(self.limit_f)
        self.sensor = cfg.sim.sensor
        self._noise = np.random.default_rng(self.sensor.noise_seed)
        self._pending: deque[Array] = deque()  # commands on their way (sensor.delay_samples)
        self._K = np.asarray(cfg.sim.arm.stiffness_matrix())
        self.state = self.plant.initial_state(cfg.sim.arm.initial)
        self.sample: Sample = self._measure(self.plant.sample(self.state))
        self.saturated = 0

    def _measure(self, s: Sample) -> Sample:
        """What the arm publishes of sample ``s`` (sensor.encoder_bits: q, θ rounded to the
        encoder's step, K(θ − q) from them); ``s`` itself for exact encoders."""
        bits = self.sensor.encoder_bits
        if not bits:
            return s
        step = 2.0 * math.pi / 2.0**bits
        q, theta = np.round(s.q / step) * step, np.round(s.theta / step) * step
        return replace(s, q=q, theta=theta, tau_spring=self._K @ (theta - q))

    def command(self, sample: Sample):
        ctrl = self.controller
        ref = self.machine.update(sample, lambda r: ctrl.compute(sample, r).V)
        return ref, ctrl.compute(sample, ref)

    def advance(self, U: Array):
        """Step k → k+1 under U after the arm's saturation |U_i| ≤ torque_limit_i.

        With the sensor section's imperfections: U acts ``delay_samples`` steps later (brakes
        on until the first command arrives), plus Gaussian ``torque_noise`` after saturation.
        """
        sensor = self.sensor
        brake = False
        if sensor.delay_samples:
            self._pending.append(U)
            if len(self._pending) <= sensor.delay_samples:
                brake, U = True, np.zeros_like(U)
            else:
                U = self._pending.popleft()
        u = U.tolist()
        U_sat = [min(max(x, -lim), lim) for x, lim in zip(u, self.limit_f, strict=True)]
        if U_sat != u and not brake:
            self.saturated += 1
            U = np.array(U_sat)
        if sensor.torque_noise and not brake:
            U = np.asarray(U_sat) + self._noise.normal(0.0, sensor.torque_noise, len(U_sat))
        result = self.plant.step(self.state, U, brake=brake)
        self.state = result.state
        self.sample = self._measure(self.plant.sample(self.state, result))
        return result


    # -- the compiled loop (compiled_loop.run_samples) ------------------------------------------
    def compiled_supported(self) -> bool:
        """Whether :func:`.compiled_loop.run_samples` can run this loop's samples (not with the
        sensor section's imperfections: :meth:`advance` and :meth:`_measure` then run them)."""
        plant, ctrl = self.plant, self.controller
        return (
            jit.ENABLED
            and self.sensor.ideal  # encoder, noise and delay: the interpreted loop only
            and plant.kernel is not None
            and plant.model.n == 2
            and getattr(ctrl, "kernel", None) is not None
            and ctrl.kernel.gains is ctrl.gains
            and type(ctrl) in (FlexibleController, RigidController)
        )

    def phase_arguments(self) -> tuple | None:
        """The arguments of :func:`.compiled_loop.run_samples` for the samples from the current
        one on: (plant, controller, reference, guards, phase code), the named tuples of
        :mod:`.compiled_loop`; None if the next sample needs the interpreted machine."""
        num = self.machine.numeric(self.sample.t)
        if num is None or num.force_set.shape[0] > 2:
            return None
        plan = self.plan
        plant = compiled_loop.PlantArgs(
            *self.plant.kernel.compiled_arguments, self.plant.contact_bits(self.state.contact),
            self.limit,
        )  # fmt: skip
        ctrl = compiled_loop.ControllerArgs(
            *self.controller.kernel.compiled_arguments, type(self.controller) is RigidController,
            compiled_loop.LAW_CODES[num.law], num.force_set,
        )  # fmt: skip
        ref = compiled_loop.ReferenceArgs(
            plan.circle_data, plan.polygon.data, num.segment, plan.model.l1, plan.model.l2,
            float(plan.elbow), num.lambda_args,
        )  # fmt: skip
        return plant, ctrl, ref, num.guards, num.phase_index

    def resync(self, k: int, rows: dict[str, Any], held: int) -> None:
        """State and sample k from row k of the run's arrays (after compiled samples)."""
        t = float(rows["t"][k])
        contact = self.plant.contact_memory(held)

        def row(key: str) -> Array:
            a = rows[key][k].copy()
            a.setflags(write=False)
            return a

        q, dq, theta, dtheta = row("q"), row("dq"), row("theta"), row("dtheta")
        self.state = PlantState(t, q, dq, theta, dtheta, contact)
        self.sample = Sample(t, q, dq, row("tau"), theta, dtheta, row("U"), row("gap"),
                             row("dgap"), row("lambda_"), row("wrench"))  # fmt: skip


def build_loop(cfg: RunConfig, law: str | None = None) -> Loop:
    return Loop(cfg, law)


def trace(cfg: RunConfig, duration: float, law: str | None = None) -> Iterator[tuple]:
    """The closed loop sample by sample, (sample, reference, command, phase changed), for tests
    and benchmarks; stops early on a non-finite command."""
    loop = Loop(cfg, law)
    n_trans = 0
    for _ in range(math.floor(duration / cfg.sim.integrator.h + 1e-9)):
        s = loop.sample
        ref, cmd = loop.command(s)
        changed = len(loop.machine.transitions) != n_trans
        n_trans = len(loop.machine.transitions)
        yield s, ref, cmd, changed
        if not np.all(np.isfinite(cmd.U)):
            return
        loop.advance(cmd.U)


def simulate(
    cfg: RunConfig,
    duration: float,
    *,
    law: str | None = None,
    progress: bool = False,
    sink: Any = None,
    compiled: bool | None = None,
) -> RunResult:
    """Run plant + controller + phase logic for ``duration`` seconds (lockstep semantics).

    ``sink`` (optional), e.g. a bag recorder, is bound to the per-sample arrays
    (``sink.bind(rows)``) and told ``sink.write_step(k, stamp_ns, phase_state, changed)`` once
    row k is complete, or ``sink.write_steps(k0, k1)`` once rows k0 … k1 − 1 are, none of them
    changing the phase.

    ``compiled`` (default: when numba is enabled and the kernels cover the model): the samples
    on which the phase machine changes nothing run in :func:`.compiled_loop.run_samples`, the
    others in the interpreted body (:meth:`_Run.samples`); both evaluate the same functions, so
    the values are those of ``compiled=False`` bit for bit (test/test_jit.py).
    """
    loop = Loop(cfg, law)
    n = math.floor(duration / cfg.sim.integrator.h + 1e-9)
    rec, rows = _run_arrays(n, loop.plant.model.n, loop.plant.constraints.m)
    if sink is not None:
        sink.bind({**rec, **{key: rows[key] for key in ("stamp", "tau", "wrench", "V")}})
    fast = loop.compiled_supported() if compiled is None else compiled
    if fast and not loop.compiled_supported():
        raise ValueError("simulate(compiled=True): numba is not enabled or no kernel covers "
                         "this model")
    run = _Run(loop, rows, n, sink, progress, duration)
    k, status, message = run.samples(fast)
    if progress:
        _progress(1.0, duration, duration)
        sys.stderr.write("\n")
    machine = loop.machine
    if status == "ok" and machine.timeouts:  # the task went on, but not as (3) says
        more = len(machine.timeouts) - 1
        status = "timeout"
        message = machine.timeouts[0] + (f" (and {more} more)" if more else "")
    last = k + 1
    t_arr = rows["t"]
    rec["tip"][:last] = loop.plant.model.tips(rows["q"][:last])
    out = {key: val[:last] for key, val in rec.items()}
    return RunResult(
        t=t_arr[:last],
        V=rows["V"][:last],
        phase=rows["phase"][:last],
        cycles=machine.cycles,
        detaches=machine.detaches,
        transitions=machine.transitions,
        counters={"steps": last - 1, "saturated_commands": loop.saturated,
                  "rounds": int((t_arr[last - 1] + 1e-9) // loop.plan.period)},
        status=status,
        message=message,
        wall_time=time.perf_counter() - run.wall0,
        **out,
    )


def _run_arrays(n: int, nj: int, m: int) -> tuple[dict[str, Array], dict[str, Any]]:
    """(RunResult's per-sample arrays but t, V, phase; every array of the run by name), n + 1
    rows each (the same arrays in both)."""
    rec = {k: np.zeros((n + 1, nj)) for k in ("q", "dq", "theta", "dtheta", "U", "U_cmd")}
    rec.update({k: np.zeros((n + 1, m)) for k in ("gap", "dgap", "lambda_", "lambda_d")})
    rec.update({k: np.zeros((n + 1, 2)) for k in ("tip", "p_d", "p_nc")})
    rows = {**rec, "t": np.zeros(n + 1), "V": np.zeros(n + 1),
            "phase": np.zeros(n + 1, dtype=np.int8), "stamp": np.zeros(n + 1, dtype=np.int64),
            "tau": np.zeros((n + 1, nj)), "wrench": np.zeros((n + 1, 2))}  # fmt: skip
    return rec, rows


class _Run:
    """The sample loop of :func:`simulate`: rows k = 0 … n, interpreted or compiled stretches."""

    def __init__(self, loop: Loop, rows: dict[str, Any], n: int, sink: Any, progress: bool,
                 duration: float) -> None:  # fmt: skip
        self.loop, self.rows, self.n, self.sink = loop, rows, n, sink
        self.progress, self.duration = progress, duration
        self.wall0 = self.last_report = time.perf_counter()
        self.run_rows = compiled_loop.RunRows(**{f: rows[f] for f in compiled_loop.RunRows._fields})

    def samples(self, fast: bool) -> tuple[int, str, str]:
        """Rows 0 … n (or up to the sample that stopped the run): (last k, status, message)."""
        loop, n, sink, rows = self.loop, self.n, self.sink, self.rows
        machine = loop.machine
        n_trans = 0
        k = 0
        while k <= n:
            s = loop.sample  # sample k's states: row k (the command part follows)
            self._states(k, s)
            if fast and k > 0 and (args := loop.phase_arguments()) is not None:
                k, reason = self._compiled(k, args)
                s = loop.sample
                if reason == compiled_loop.NON_FINITE:
                    return k, "error", f"non-finite command at t = {s.t:.4f} s"
                if reason == compiled_loop.DONE:
                    return k, "ok", ""
                self._report(k, s.t)
            ref, cmd = loop.command(s)
            rows["U_cmd"][k], rows["lambda_d"][k] = cmd.U, cmd.lambda_d
            rows["p_d"][k], rows["p_nc"][k] = ref.p_d, ref.p_nc
            rows["V"][k] = cmd.V
            rows["phase"][k] = PHASE_INDEX[machine.phase]
            changed = len(machine.transitions) != n_trans
            if sink is not None:
                sink.saturated = loop.saturated  # the arm's commands_saturated, for diagnostics
                sink.write_step(k, s.stamp_ns, machine.state(s.t) if changed or k == 0 else None,
                                changed)  # fmt: skip
            n_trans = len(machine.transitions)
            if not (math.isfinite(cmd.V) and all(map(math.isfinite, cmd.U.tolist()))):
                return k, "error", f"non-finite command at t = {s.t:.4f} s"
            if machine.failure:  # the task cannot leave its phase (PhaseMachine.failure)
                return k, "stuck", f"{machine.failure}; run stopped at t = {s.t:.3f} s"
            if k == n:
                break
            loop.advance(cmd.U)
            k += 1
            self._report(k, s.t)
        return k, "ok", ""

    def _states(self, k: int, s: Sample) -> None:
        """Row k's states from sample k."""
        r = self.rows
        r["t"][k], r["q"][k], r["dq"][k], r["theta"][k], r["dtheta"][k] = (s.t, s.q, s.dq,
                                                                          s.theta, s.dtheta)
        r["U"][k], r["gap"][k], r["dgap"][k], r["lambda_"][k] = s.U, s.gap, s.dgap, s.lambda_
        r["stamp"][k], r["tau"][k], r["wrench"][k] = s.stamp_ns, s.tau_spring, s.wrench

    def _compiled(self, k: int, args: tuple) -> tuple[int, int]:
        """Samples from k in :func:`.compiled_loop.run_samples`; the loop resynchronised on the
        sample it returned at: (that k, reason)."""
        loop, sink = self.loop, self.sink
        k_stop, reason, held, sat = compiled_loop.run_samples(
            k, self.n, loop.plant.h_ns, loop.plant.inv_h, *args, self.run_rows
        )
        loop.saturated += sat
        done = reason in (compiled_loop.DONE, compiled_loop.NON_FINITE)
        if sink is not None:
            sink.saturated = loop.saturated
            sink.write_steps(k, k_stop + 1 if done else k_stop)
        if k_stop > k:
            loop.resync(k_stop, self.rows, held)
        return k_stop, reason

    def _report(self, k: int, t: float) -> None:
        if self.progress and time.perf_counter() - self.last_report > 0.5:
            self.last_report = time.perf_counter()
            _progress(k / self.n, t, self.duration)


def _warm_up() -> None:
    """Compile (or load) every kernel with the types a run uses: one period of the default
    task, every phase (:func:`flexjoint_common.jit.warm_up`)."""
    from flexjoint_common.config import default_config_path

    cfg = load_run_config(default_config_path())
    simulate(cfg, cfg.plan.period * 1.2 if cfg.plan is not None else 12.0)


def _progress(frac: float, t: float, duration: float) -> None:
    width = 30
    done = int(frac * width)
    sys.stderr.write(f"\r[{'#' * done}{'.' * (width - done)}] t = {t:6.2f} / {duration:.2f} s")
    sys.stderr.flush()
