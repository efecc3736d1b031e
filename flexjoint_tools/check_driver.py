"""``flexjoint check-driver``: does a live arm (simulated or real) honour CONTRACT.md?

Run::

    flexjoint check-driver [--duration S] [--namespace NS] [--config FILE] [--allow-faults]

against an arm that is up and otherwise idle: no controller, no other publisher on
``motor_command``, the arm in ``waiting`` (brakes on). The check drives the arm itself, with
small torques: gravity compensation from the configuration's model plus a weak PD holding the
motors where they were, ``U = G(q̄) + K_p (θ̄ − θ) − K_d θ̇`` with θ̄ the braked motor angles and q̄
the link angles at rest there (:func:`hold_law`); for the saturation check, one doublet per
joint (+1.5 and −1.5 × ``torque_limit`` on two consecutive steps, so the arm applies ±limit for
one step each). It prints one ``PASS`` / ``FAIL`` line per check with its figures and exits 0
only if every check passes (1 otherwise; 2 for a bad configuration or arguments).

Sequence (wall time ≈ S + 4 s)
    connect (samples on the four state topics, diagnostics, a subscriber on motor_command) →
    observe ``waiting`` 0.3 s → command with the hold law for S seconds (``running``) →
    saturation doublets → malformed commands, one per step after a valid one → stop commanding
    until the arm latches the fault → one valid command (must be ignored) → ``reset_fault`` →
    observe ``waiting`` 0.2 s. The arm is left in ``waiting``, brakes on. Interrupted (Ctrl-C),
    it stops commanding, so the arm latches its fault (brakes on) as the contract says.

Checks
    ``names``  joint_states and motor_states carry the configuration's joints, in one order
    across both topics; constraint_states the configuration's constraints.
    ``rates``  sample rate from the stamps and from the receive times (1 kHz, or ``--rate``,
    ± tolerance);
    with an arm in sim time (it publishes ``/clock``: the simulator's lockstep mode) the rate is
    the steps per simulated second and the wall-clock rate is reported as N/A. (In lockstep the
    deadline check waits ``max_missed_commands`` × ``simulator.lockstep_timeout``: run that
    simulator with a short timeout, e.g. ``-p simulator.lockstep_timeout:=0.01``.)
    ``stamps``  identical across the four state topics of a step; strictly increasing (in sim
    time a re-publication of the held sample, same stamp, is tolerated and counted).
    ``units``  finite values, consistent sizes; joint_states effort = K(θ − q) with the
    configuration's K (|error| ≤ ``--effort-tolerance`` + 1 %); gaps = gᵢ(q) of the
    configuration's constraints (≤ 1 mm); λ ≥ 0, λ > 0 only in contact (gap ≤ 1 mm);
    contact_wrench frame ``world``, force = Σ λᵢ nᵢ.
    ``diagnostics``  the arm's status (``arm``, or diagnostic_updater's ``<node>: arm``) at
    ≥ 1 Hz (largest interval ≤ 1.1 s), every key of the contract, ``state`` one of waiting |
    running | fault, counters numbers.
    ``waiting``  brakes in waiting (motor_states effort 0, θ̇ ≈ 0, θ held), misses not counted;
    the first valid command makes the arm ``running``.
    ``commands``  while running, every motor_states effort is the command computed from the
    previous sample (on time) or an earlier one still held (a late command: zero-order hold);
    never a torque that was not sent.
    ``saturation``  each joint shows +torque_limit and −torque_limit on some sample (a doublet
    superseded by a newer command before a tick is legally never applied: it is sent again, at
    most 5 times), never more anywhere; ``commands_saturated`` counts each saturated command.
    ``rejection``  NaN, wrong size, unknown, duplicated and missing names, non-empty position,
    non-empty velocity, stale stamp: each rejected (``commands_rejected`` + 8), the arm stays
    ``running`` on the last valid command (none of their values is ever applied).
    ``fault``  after the commands stop, the held U is applied for ``max_missed_commands`` (+ 1
    if the last command was on time, − the misses already counted before the stop) samples,
    then ``fault``: brakes (effort 0, θ̇ ≈ 0; in sim time the arm holds its sample instead), a
    valid command is ignored (the state stays ``fault``); ``reset_fault`` (std_srvs/Trigger in
    the arm's namespace) succeeds and returns the arm to ``waiting``. ``max_missed_commands``
    comes from the arm's diagnostics if it reports it, else from the configuration's
    ``simulator`` section, else the contract's 20.

    Counters are compared exactly, except where the arm's own ``commands_received`` shows that
    commands never reached it (its subscriber queue, keep-last 10, overflowed under load): then
    the count may fall short by as many, and the line says so.

``--allow-faults``
    Tolerates faults the check did not provoke. By default an arm found in ``fault`` at the
    start, or a fault latched while the check is commanding (e.g. this Python process missed
    ``max_missed_commands`` deadlines in a row on a loaded machine or a slow network), fails the
    run. With the flag, the check calls ``reset_fault`` and carries on (the interrupted step is
    run again, after at most three such resets it gives up); the faults and their reasons are
    reported in the ``waiting`` / ``commands`` lines. The deliberate deadline → fault → reset
    sequence is part of every run.

Discovery stays on this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) unless the
environment sets the range (a driver on another computer: README, "Running across machines").
ROS is imported only when the check runs (this module is core code: ``flexjoint --help`` and
the analysis functions work without ROS). The analysis is pure functions of a
:class:`Recording` (tested on synthetic data); the probe that fills it is :func:`run`.
"""

from __future__ import annotations

import argparse
import gc
import math
import signal
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flexjoint_common import contract
from flexjoint_common.config import (
    ArmParams,
    ConstraintSetParams,
    default_config_path,
    load_sections,
)
from flexjoint_common.constraints import HalfPlaneSet
from flexjoint_common.model import ArmModel, build_model
from flexjoint_common.ros.signals import STOP
from flexjoint_common.schema import ConfigError, read_param_file

__all__ = [
    "CheckResult",
    "Recording",
    "StateMsg",
    "add_arguments",
    "check_commands",
    "check_diagnostics",
    "check_fault",
    "check_names",
    "check_rates",
    "check_rejection",
    "check_saturation",
    "check_stamps",
    "check_units",
    "check_waiting",
    "hold_law",
    "run",
]

Array = NDArray[np.float64]
_NS = 1_000_000_000

NOMINAL_RATE_HZ = 1000.0  # CONTRACT.md: the state topics at 1 kHz
DIAG_MAX_INTERVAL_S = 1.1  # ≥ 1 Hz, with 10 % for scheduling
DEFAULT_MAX_MISSED = 20  # CONTRACT.md default of max_missed_commands
BRAKE_VELOCITY_TOL = 1e-3  # |θ̇| of a braked motor [rad/s]
BRAKE_DRIFT_TOL = 1e-3  # motion of a braked motor [rad]
GAP_TOL = 1e-3  # |g − g(q)| and "in contact" [m]
LAMBDA_TOL = 1e-9  # λ ≥ −this [N]
FORCE_ON = 1e-6  # λ above this is a contact force [N]
SAME_TOL = 1e-6  # "equal" torques: |a − b| ≤ SAME_TOL (1 + |b|) [N m]
SATURATION_FACTOR = 1.5  # the saturation check asks for this × torque_limit
WAITING_S = 0.3
AFTER_FAULT_S = 0.2
AFTER_IGNORED_S = 0.1
AFTER_RESET_S = 0.2
MAX_RECOVERIES = 3  # --allow-faults: unexpected faults reset before giving up


# --- records (what the probe saw) -----------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class StateMsg:
    """One sensor_msgs/JointState as received; ``recv_ns`` is a monotonic clock [ns]."""

    recv_ns: int
    stamp_ns: int
    name: tuple[str, ...]
    position: tuple[float, ...]
    velocity: tuple[float, ...]
    effort: tuple[float, ...]


@dataclass(frozen=True, slots=True)
class WrenchMsg:
    """One geometry_msgs/WrenchStamped as received."""

    recv_ns: int
    stamp_ns: int
    frame_id: str
    force: tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class DiagMsg:
    """The arm's diagnostic status (key -> value strings; None if the array had none)."""

    recv_ns: int
    status: dict[str, str] | None


@dataclass(frozen=True, slots=True)
class ProbeSpan:
    """A span of the run, by receive time [ns], with what was sent in it."""

    name: str
    start_ns: int
    end_ns: int


@dataclass
class Recording:
    """Everything the probe received and sent, in receive order."""

    joint: list[StateMsg] = field(default_factory=list)
    motor: list[StateMsg] = field(default_factory=list)
    constraint: list[StateMsg] = field(default_factory=list)
    wrench: list[WrenchMsg] = field(default_factory=list)
    diag: list[DiagMsg] = field(default_factory=list)
    clock: list[int] = field(default_factory=list)  # /clock stamps [ns]
    sent: dict[int, Array] = field(default_factory=dict)  # valid commands: stamp -> U (config)
    published: list[int] = field(default_factory=list)  # publish time of every command [ns]
    phases: list[ProbeSpan] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  # unexpected faults etc.

    def phase(self, name: str) -> ProbeSpan | None:
        return next((p for p in reversed(self.phases) if p.name == name), None)

    @property
    def sim_time(self) -> bool:
        """The arm publishes /clock with its sample stamps (sim time, e.g. lockstep)."""
        if len(self.clock) < 2 or not self.joint:
            return False
        return bool(set(self.clock) & {m.stamp_ns for m in self.joint})


@dataclass(frozen=True, slots=True)
class CheckResult:
    """One check: PASS or FAIL, with the figures behind it."""

    name: str
    passed: bool
    detail: str

    def line(self) -> str:
        return f"{'PASS' if self.passed else 'FAIL'} {self.name}: {self.detail}"


def _result(name: str, problems: list[str], figures: str) -> CheckResult:
    if problems:
        return CheckResult(name, False, "; ".join(problems) + (f" ({figures})" if figures else ""))
    return CheckResult(name, True, figures)


def _fmt_names(names: Sequence[str]) -> str:
    return "[" + ", ".join(names) + "]"


# --- columns --------------------------------------------------------------------------------------
def _in(msgs: Sequence[Any], phase: ProbeSpan | None) -> list[Any]:
    if phase is None:
        return []
    return [m for m in msgs if phase.start_ns <= m.recv_ns < phase.end_ns]


def _fresh(msgs: Sequence[StateMsg], phase: ProbeSpan | None) -> list[StateMsg]:
    """The samples first received in ``phase``: re-publications of a held sample (same stamp,
    sim time) count once, where they first arrived."""
    if phase is None:
        return []
    seen: set[int] = set()
    out = []
    for m in msgs:
        if m.stamp_ns in seen:
            continue
        seen.add(m.stamp_ns)
        if phase.start_ns <= m.recv_ns < phase.end_ns:
            out.append(m)
    return out


def _columns(msgs: Sequence[StateMsg], names: Sequence[str], fld: str) -> Array:
    """(N, len(names)) values of ``fld`` matched by name; NaN where missing or mis-sized."""
    out = np.full((len(msgs), len(names)), np.nan)
    for i, m in enumerate(msgs):
        values = getattr(m, fld)
        if len(values) != len(m.name):
            continue
        index = {s: k for k, s in enumerate(m.name)}
        for j, s in enumerate(names):
            k = index.get(s)
            if k is not None:
                out[i, j] = values[k]
    return out


def _by_stamp(msgs: Sequence[Any]) -> dict[int, Any]:
    return {m.stamp_ns: m for m in msgs}


def _same(a: Array, b: Array) -> bool:
    return bool(np.all(np.abs(a - b) <= SAME_TOL * (1.0 + np.abs(b))))


def _number(value: str | None) -> float | None:
    try:
        return float(value) if value is not None else None
    except ValueError:
        return None


def _statuses(rec: Recording, phase: ProbeSpan | None = None) -> list[dict[str, str]]:
    msgs = rec.diag if phase is None else _in(rec.diag, phase)
    return [d.status for d in msgs if d.status is not None]


def _counter(status: dict[str, str] | None, key: str) -> int | None:
    value = _number(None if status is None else status.get(key))
    return None if value is None or not math.isfinite(value) else int(value)


# --- the checks (pure) ----------------------------------------------------------------------------
def check_names(rec: Recording, joints: Sequence[str], constraints: Sequence[str]) -> CheckResult:
    """joint_states / motor_states names = the configuration's joints, one order on both;
    constraint_states names = the configuration's constraints."""
    problems = []
    seen = {}
    for topic, msgs, expected in (
        (contract.JOINT_STATES, rec.joint, joints),
        (contract.MOTOR_STATES, rec.motor, joints),
        (contract.CONSTRAINT_STATES, rec.constraint, constraints),
    ):
        if not msgs:
            problems.append(f"no {topic} received")
            continue
        orders = {m.name for m in msgs}
        if len(orders) > 1:
            problems.append(f"{topic} names change: {sorted(map(_fmt_names, orders))}")
        order = msgs[0].name
        seen[topic] = order
        if len(set(order)) != len(order):
            problems.append(f"{topic} names {_fmt_names(order)} are duplicated")
        if sorted(order) != sorted(expected):
            problems.append(
                f"{topic} names {_fmt_names(order)} are not the configuration's "
                f"{_fmt_names(expected)}"
            )
    js, ms = seen.get(contract.JOINT_STATES), seen.get(contract.MOTOR_STATES)
    if js is not None and ms is not None and js != ms:
        problems.append(f"joint_states order {_fmt_names(js)} != motor_states {_fmt_names(ms)}")
    order = "" if js is None else (" (config order)" if list(js) == list(joints)
                                   else " (not the config order; consumers match by name)")
    figures = (f"joint_states/motor_states {_fmt_names(js or ())}{order}, constraint_states "
               f"{_fmt_names(seen.get(contract.CONSTRAINT_STATES, ()))}")  # fmt: skip
    return _result("names", problems, figures)


def _rates(
    msgs: Sequence[StateMsg], rate_hz: float = NOMINAL_RATE_HZ
) -> tuple[float, float, float, int]:
    """(rate from stamps, rate from receive times [Hz], largest stamp gap [s], gaps > 1.5
    periods of ``rate_hz``)."""
    stamps = np.unique(np.array([m.stamp_ns for m in msgs], dtype=np.int64))
    recv = np.array([m.recv_ns for m in msgs], dtype=np.int64)
    if len(stamps) < 2:
        return math.nan, math.nan, math.nan, 0
    span = stamps[-1] - stamps[0]
    rate_stamp = (len(stamps) - 1) * _NS / span
    rate_recv = (len(msgs) - 1) * _NS / max(int(recv[-1] - recv[0]), 1)
    gaps = np.diff(stamps)
    long_gaps = int(np.sum(gaps > 1.5 * _NS / rate_hz))
    return rate_stamp, rate_recv, float(gaps.max()) / _NS, long_gaps


def check_rates(
    rec: Recording, tolerance: float = 0.1, rate_hz: float = NOMINAL_RATE_HZ
) -> CheckResult:
    """Sample rate of the four state topics: ``rate_hz`` (the contract's 1 kHz, or the arm's
    own, e.g. 500 Hz) ± tolerance, from stamps and receive times (receive times N/A in sim
    time)."""
    lo, hi = rate_hz * (1 - tolerance), rate_hz * (1 + tolerance)
    problems = []
    figures = []
    sim = rec.sim_time
    for topic, msgs in (
        (contract.JOINT_STATES, rec.joint),
        (contract.MOTOR_STATES, rec.motor),
        (contract.CONSTRAINT_STATES, rec.constraint),
        (contract.CONTACT_WRENCH, rec.wrench),
    ):
        if len(msgs) < 2:
            problems.append(f"{topic}: {len(msgs)} samples")
            continue
        r_stamp, r_recv, gap, long_gaps = _rates(msgs, rate_hz)
        if not lo <= r_stamp <= hi:
            problems.append(f"{topic} at {r_stamp:.1f} Hz by stamps")
        if not sim and not lo <= r_recv <= hi:
            problems.append(f"{topic} at {r_recv:.1f} Hz by receive times")
        if topic == contract.JOINT_STATES:
            wall = "N/A (sim time: the arm steps on commands)" if sim else f"{r_recv:.1f} Hz"
            figures.append(
                f"joint_states {r_stamp:.1f} Hz by stamps{' (steps per sim second)' if sim else ''}"
                f", {wall} by receive times, {len(msgs)} samples, largest gap {gap * 1e3:.2f} ms, "
                f"{long_gaps} gaps > 1.5 periods"
            )
    statuses = _statuses(rec)
    reported = _number(statuses[-1].get("rate_hz")) if statuses else None
    if reported is not None:
        figures.append(f"diagnostics rate_hz {reported:g}")
    figures.append(f"expected {rate_hz:g} Hz ±{tolerance:.0%}")
    return _result("rates", problems, ", ".join(figures))


def check_stamps(rec: Recording) -> CheckResult:
    """Stamps identical across the four state topics of a step, strictly increasing."""
    problems = []
    topics = (
        (contract.JOINT_STATES, rec.joint),
        (contract.MOTOR_STATES, rec.motor),
        (contract.CONSTRAINT_STATES, rec.constraint),
        (contract.CONTACT_WRENCH, rec.wrench),
    )
    republished = 0
    for topic, msgs in topics:
        stamps = np.array([m.stamp_ns for m in msgs], dtype=np.int64)
        d = np.diff(stamps)
        back, repeats = int(np.sum(d < 0)), int(np.sum(d == 0))
        if back:
            problems.append(f"{topic}: {back} stamps go backwards")
        if repeats and not rec.sim_time:
            problems.append(f"{topic}: {repeats} repeated stamps")
        if topic == contract.JOINT_STATES:
            republished = repeats
    sets = [{m.stamp_ns for m in msgs} for _, msgs in topics]
    figures = ""
    if all(sets):
        lo = max(min(s) for s in sets)
        hi = min(max(s) for s in sets)
        common = [{x for x in s if lo <= x <= hi} for s in sets]
        union = set().union(*common)
        unmatched = len(union) - len(set.intersection(*common))
        if unmatched:
            problems.append(f"{unmatched} steps whose stamp is not on all four topics")
        figures = f"{len(union)} steps with one stamp on all four topics, strictly increasing"
    else:
        problems.append("a state topic received nothing")
    if rec.sim_time and republished:
        figures += f" but for {republished} re-publications of a held sample (sim time)"
    return _result("stamps", problems, figures)


def check_units(
    rec: Recording,
    model: ArmModel,
    constraints: HalfPlaneSet,
    effort_tolerance: float = 0.01,
) -> CheckResult:
    """Finite values and sizes; τ = K(θ − q); gaps = g(q); λ ≥ 0 only in contact; the wrench."""
    problems = []
    joints = list(model.joint_names)
    names = list(constraints.names)
    for topic, msgs in (
        (contract.JOINT_STATES, rec.joint),
        (contract.MOTOR_STATES, rec.motor),
        (contract.CONSTRAINT_STATES, rec.constraint),
    ):
        bad_size = sum(1 for m in msgs
                       if not len(m.position) == len(m.velocity) == len(m.effort) == len(m.name))
        if bad_size:
            problems.append(f"{topic}: {bad_size} messages with position/velocity/effort sizes "
                            "that differ from the names'")  # fmt: skip
        values = [v for m in msgs for v in (*m.position, *m.velocity, *m.effort)]
        if not np.all(np.isfinite(values)):
            problems.append(f"{topic}: non-finite values")
    motors = _by_stamp(rec.motor)
    cons = _by_stamp(rec.constraint)
    pairs = [(j, motors[j.stamp_ns]) for j in rec.joint if j.stamp_ns in motors]
    tau_err = gap_err = math.nan
    if pairs:
        js = [p[0] for p in pairs]
        ms = [p[1] for p in pairs]
        q = _columns(js, joints, "position")
        tau = _columns(js, joints, "effort")
        theta = _columns(ms, joints, "position")
        expected = (theta - q) @ np.asarray(model.K).T
        err = np.abs(tau - expected)
        tau_err = float(np.nanmax(err)) if np.isfinite(err).any() else math.nan
        allowed = effort_tolerance + 0.01 * np.abs(expected)
        if not np.all(err <= allowed):
            problems.append(f"joint_states effort != K(θ − q) with the configuration's K: max "
                            f"error {tau_err:.3g} N m")  # fmt: skip
        with_gaps = [(j, cons[j.stamp_ns]) for j in js if j.stamp_ns in cons]
        if with_gaps and names:
            qg = _columns([p[0] for p in with_gaps], joints, "position")
            g = _columns([p[1] for p in with_gaps], names, "position")
            g_model = np.array([constraints.gap(model, qi) for qi in qg])
            gerr = np.abs(g - g_model)
            gap_err = float(np.nanmax(gerr)) if np.isfinite(gerr).any() else math.nan
            if not np.all(gerr <= GAP_TOL):
                problems.append(f"gaps != g(q) of the configuration's constraints: max error "
                                f"{gap_err:.3g} m")  # fmt: skip
    else:
        problems.append("no joint_states / motor_states pair with one stamp")
    lam_min = math.nan
    if rec.constraint and names:
        gap = _columns(rec.constraint, names, "position")
        lam = _columns(rec.constraint, names, "effort")
        lam_min = float(np.nanmin(lam)) if np.isfinite(lam).any() else math.nan
        if np.any(lam < -LAMBDA_TOL):
            problems.append(f"λ < 0 (min {lam_min:.3g} N)")
        far = (lam > FORCE_ON) & (gap > GAP_TOL)
        if np.any(far):
            problems.append(f"{int(far.sum())} samples with λ > 0 at a gap > {GAP_TOL:g} m")
        wrenches = _by_stamp(rec.wrench)
        rows = [(i, wrenches[m.stamp_ns]) for i, m in enumerate(rec.constraint)
                if m.stamp_ns in wrenches]  # fmt: skip
        if rows:
            idx = [i for i, _ in rows]
            force = np.array([w.force[:2] for _, w in rows])
            expected = lam[idx] @ constraints.normals
            ferr = np.abs(force - expected)
            if not np.all(ferr <= 1e-6 + 0.01 * np.abs(expected)):
                problems.append(f"contact_wrench force != Σ λᵢ nᵢ (max error "
                                f"{float(np.nanmax(ferr)):.3g} N)")  # fmt: skip
    frames = {w.frame_id for w in rec.wrench}
    if frames != {contract.WORLD_FRAME}:
        problems.append(f"contact_wrench frame {sorted(frames)}, expected ['world']")
    if not rec.wrench:
        problems.append("no contact_wrench received")
    figures = (f"max |τ − K(θ − q)| {tau_err:.2g} N m, max |g − g(q)| {gap_err:.2g} m, "
               f"min λ {lam_min:.3g} N, contact_wrench frame {'/'.join(sorted(frames)) or '-'}")
    return _result("units", problems, figures)


def check_diagnostics(rec: Recording) -> CheckResult:
    """The arm's status at ≥ 1 Hz with the contract's keys and state values."""
    problems = []
    msgs = rec.diag
    if not msgs:
        return CheckResult("diagnostics", False, "no diagnostics received")
    nameless = sum(1 for d in msgs if d.status is None)
    if nameless:
        arm = contract.ARM_DIAGNOSTIC_NAME
        problems.append(f"{nameless} arrays without a status named '{arm}' "
                        f"or '<node>: {arm}'")  # fmt: skip
    statuses = [d for d in msgs if d.status is not None]
    missing: set[str] = set()
    bad_state: set[str] = set()
    bad_number: set[str] = set()
    for d in statuses:
        st = d.status or {}
        missing |= {k for k in contract.DIAGNOSTIC_KEYS if k not in st}
        if st.get("state") not in contract.ARM_STATES:
            bad_state.add(str(st.get("state")))
        for key in contract.DIAGNOSTIC_KEYS[2:]:
            if key in st and _number(st[key]) is None:
                bad_number.add(f"{key}={st[key]!r}")
    if missing:
        problems.append(f"keys missing: {', '.join(sorted(missing))}")
    if bad_state:
        problems.append(f"state values {sorted(bad_state)} not in {list(contract.ARM_STATES)}")
    if bad_number:
        problems.append(f"not numbers: {', '.join(sorted(bad_number))}")
    recv = np.array([d.recv_ns for d in statuses], dtype=np.int64)
    span = (recv[-1] - recv[0]) / _NS if len(recv) > 1 else 0.0
    interval = float(np.diff(recv).max()) / _NS if len(recv) > 1 else math.inf
    if len(recv) < 2 or span < 1.0:
        problems.append(f"{len(recv)} statuses over {span:.2f} s: too few to measure 1 Hz")
    elif interval > DIAG_MAX_INTERVAL_S:
        problems.append(f"largest interval {interval:.2f} s (> {DIAG_MAX_INTERVAL_S:g} s)")
    states = []
    for d in statuses:
        s = (d.status or {}).get("state", "?")
        if not states or states[-1] != s:
            states.append(s)
    rate = (len(recv) - 1) / span if span > 0 else math.nan
    figures = (f"{len(statuses)} statuses, {rate:.2f} Hz, largest interval {interval:.2f} s, "
               f"states {' > '.join(states)}")  # fmt: skip
    return _result("diagnostics", problems, figures)


def _braked(ms: Sequence[StateMsg], joints: Sequence[str]) -> tuple[bool, float, float, float]:
    """(all effort 0, max |θ̇|, θ drift, max |effort|) over ``ms``."""
    if not ms:
        return False, math.nan, math.nan, math.nan
    eff = _columns(ms, joints, "effort")
    vel = _columns(ms, joints, "velocity")
    pos = _columns(ms, joints, "position")
    return (
        bool(np.all(eff == 0.0)),
        float(np.nanmax(np.abs(vel))),
        float(np.nanmax(np.abs(pos - pos[0]))),
        float(np.nanmax(np.abs(eff))),
    )


def check_waiting(rec: Recording, joints: Sequence[str]) -> CheckResult:
    """Brakes in waiting, misses not counted; the first valid command makes it running."""
    problems = []
    phase = rec.phase("waiting")
    ms = _in(rec.motor, phase)  # in sim time: the held sample 0, re-published
    zero, vmax, drift, emax = _braked(ms, joints)
    if not ms:
        problems.append("no samples while waiting")
    else:
        if not zero:
            problems.append(f"motor_states effort {emax:.3g} N m while waiting (brakes: 0)")
        if vmax > BRAKE_VELOCITY_TOL:
            problems.append(f"|θ̇| up to {vmax:.3g} rad/s while waiting (brakes)")
        if drift > BRAKE_DRIFT_TOL:
            problems.append(f"θ moved {drift:.3g} rad while waiting (brakes)")
    states = {s.get("state") for s in _statuses(rec, phase)}
    if states - {contract.WAITING}:
        problems.append(f"diagnostics state {sorted(map(str, states))} while waiting")
    missed = [_counter(s, "commands_missed") for s in _statuses(rec, phase)]
    missed = [m for m in missed if m is not None]
    if len(set(missed)) > 1:
        problems.append(f"commands_missed counted while waiting ({missed[0]} -> {missed[-1]})")
    running = rec.phase("running")
    run_states = [s.get("state") for s in _statuses(rec, running)]
    if contract.RUNNING not in run_states:
        problems.append("no diagnostics state 'running' after the first valid command")
    figures = (f"{len(ms)} samples braked (effort 0, max |θ̇| {vmax:.2g} rad/s, θ drift "
               f"{drift:.2g} rad), then running on the first valid command")
    notes = [n for n in rec.notes if n.startswith("waiting")]
    if notes:
        figures += "; " + "; ".join(notes)
    return _result("waiting", problems, figures)


def _applied_check(
    ms: Sequence[StateMsg], sent: dict[int, Array], joints: Sequence[str], limit: Array
) -> tuple[int, int, list[str]]:
    """(on time, late, problems): each effort must be sat(U) of the command computed from the
    previous sample (on time), or of an earlier one still held (zero-order hold of a late or
    missing command); anything else was never sent as a valid command."""
    on_time = late = foreign = 0
    if not sent or len(ms) < 2:
        return 0, 0, []
    stamps = np.array(sorted(sent), dtype=np.int64)
    applied = np.clip(np.array([sent[s] for s in stamps]), -limit, limit)
    eff = _columns(ms, joints, "effort")
    started = False
    for i in range(1, len(ms)):
        prev = ms[i - 1].stamp_ns
        k = int(np.searchsorted(stamps, prev, side="right"))  # commands stamped <= prev
        if k == 0:
            continue  # before the first command
        if not started and np.all(eff[i] == 0.0):
            continue  # still braked: the first command has not arrived yet
        started = True
        recent = applied[max(0, k - 64) : k]
        match = np.all(np.abs(recent - eff[i]) <= SAME_TOL * (1.0 + np.abs(recent)), axis=1)
        if stamps[k - 1] == prev and match[-1]:
            on_time += 1
        elif match.any():
            late += 1
        else:
            foreign += 1
    problems = []
    if foreign:
        problems.append(f"{foreign} samples apply a torque that is no valid command sent (neither "
                        "the one of the previous sample nor an earlier one held)")  # fmt: skip
    return on_time, late, problems


def check_commands(rec: Recording, joints: Sequence[str], limit: Array) -> CheckResult:
    """While running, efforts are the commands (on time) or the held one (a missed deadline)."""
    phase = rec.phase("running")
    ms = _fresh(rec.motor, phase)
    # from the first sample that applies one of ours (the transition out of waiting excluded)
    first = next((i for i in range(1, len(ms)) if ms[i - 1].stamp_ns in rec.sent), None)
    if first is None or len(ms) - first < 10:
        return CheckResult("commands", False, f"{len(ms)} samples while running, too few")
    on_time, held, problems = _applied_check(ms[first:], rec.sent, joints, limit)
    statuses = _statuses(rec, phase)
    m0, m1 = (_counter(statuses[0], "commands_missed"), _counter(statuses[-1], "commands_missed")) \
        if statuses else (None, None)
    notes = [n for n in rec.notes if n.startswith("running")]
    missed = f", commands_missed +{m1 - m0} (diagnostics)" if m0 is not None and m1 is not None \
        else ""
    figures = (f"{on_time + held} samples: {on_time} with the command of the previous sample, "
               f"{held} with an earlier one held (late commands){missed}")
    if notes:
        figures += "; " + "; ".join(notes)
    return _result("commands", problems, figures)


LOSS_GUARD_NS = 100_000_000  # a command published this long before a status has reached the arm


def _delta(rec: Recording, before: str, after: str, key: str) -> tuple[int | None, int]:
    """(change of counter ``key``, commands lost): between the last status received before
    phase ``before`` ends and the last status of phase ``after``.

    ``lost`` is how many commands the arm certainly did not receive: those published after the
    first status arrived and well before the second (``LOSS_GUARD_NS``) minus the arm's own
    ``commands_received`` change (a subscriber queue that overflowed under load). 0 normally.
    """
    p0, p1 = rec.phase(before), rec.phase(after)
    if p0 is None or p1 is None:
        return None, 0
    d0 = [d for d in rec.diag if d.status is not None and d.recv_ns < p0.end_ns]
    d1 = [d for d in _in(rec.diag, p1) if d.status is not None]
    if not d0 or not d1:
        return None, 0
    a, b = _counter(d0[-1].status, key), _counter(d1[-1].status, key)
    if a is None or b is None:
        return None, 0
    r0 = _counter(d0[-1].status, "commands_received")
    r1 = _counter(d1[-1].status, "commands_received")
    lost = 0
    if r0 is not None and r1 is not None:
        t0, t1 = d0[-1].recv_ns, d1[-1].recv_ns - LOSS_GUARD_NS
        sent = sum(1 for t in rec.published if t0 <= t <= t1)
        lost = max(0, sent - (r1 - r0))
    return b - a, lost


def _count_ok(delta: int | None, expected: int, lost: int) -> bool:
    """The counter moved by ``expected``, or by less only as far as commands were lost."""
    if delta is None:
        return False
    return delta == expected or (lost > 0 and expected - lost <= delta <= expected)


def check_saturation(
    rec: Recording, joints: Sequence[str], limit: Array, saturated: Sequence[tuple[int, Array]]
) -> CheckResult:
    """Saturated commands (``saturated``: stamp, U asked) applied at ±limit, each counted.

    A saturated command superseded before a tick (late) is never applied, which is legal: each
    joint must show +limit and −limit on some sample (the probe repeats its doublet until it
    does, at most 5 times)."""
    problems = []
    ms = _fresh(rec.motor, rec.phase("saturation"))
    eff = _columns(ms, joints, "effort")
    missing = []
    for i, name in enumerate(joints):
        for sign in (1.0, -1.0):
            if not np.any(np.abs(eff[:, i] - sign * limit[i]) <= SAME_TOL * (1 + limit[i])):
                missing.append(f"{'+' if sign > 0 else '-'}{limit[i]:g} on {name}")
    if missing:
        problems.append(f"saturated commands never applied at the limit: {', '.join(missing)}")
    seen = 2 * len(joints) - len(missing)
    all_eff = _columns(rec.motor, joints, "effort")
    peak = np.nanmax(np.abs(all_eff), axis=0) if len(all_eff) else np.zeros(len(joints))
    if np.any(peak > limit * (1 + 1e-12)):
        problems.append(f"motor_states effort up to {peak.tolist()} beyond torque_limit "
                        f"{limit.tolist()}")  # fmt: skip
    delta, lost = _delta(rec, "running", "rejection", "commands_saturated")
    if delta is None:
        problems.append("no diagnostics to count commands_saturated")
    elif not _count_ok(delta, len(saturated), lost):
        problems.append(f"commands_saturated +{delta}, expected +{len(saturated)}")
    figures = (f"{len(saturated)} commands of ±{SATURATION_FACTOR:g} × torque_limit sent, "
               f"{seen}/{2 * len(joints)} joint limits ±{limit.tolist()} N m seen applied, "
               "commands_saturated "
               f"+{'?' if delta is None else delta}, peak |effort| {peak.tolist()} N m"
               + (f", {lost} commands lost before the arm" if lost else ""))
    return _result("saturation", problems, figures)


def check_rejection(
    rec: Recording, joints: Sequence[str], limit: Array, malformed: Sequence[str]
) -> CheckResult:
    """Malformed commands (kinds in ``malformed``) rejected, counted; the arm stays running on
    the last valid command."""
    problems = []
    phase = rec.phase("rejection")
    ms = _fresh(rec.motor, phase)
    on_time, held, applied_problems = _applied_check(ms, rec.sent, joints, limit)
    problems += applied_problems
    states = {s.get("state") for s in _statuses(rec, phase)}
    if states - {contract.RUNNING}:
        problems.append(f"diagnostics state {sorted(map(str, states))} (expected running)")
    delta, lost = _delta(rec, "saturation", "rejection", "commands_rejected")
    if delta is None:
        problems.append("no diagnostics to count commands_rejected")
    elif not _count_ok(delta, len(malformed), lost):
        problems.append(f"commands_rejected +{delta}, expected +{len(malformed)}")
    figures = (f"{len(malformed)} sent ({', '.join(malformed)}), commands_rejected "
               f"+{'?' if delta is None else delta}, state running, {on_time + held} samples all "
               "on valid commands" + (f", {lost} commands lost before the arm" if lost else ""))
    return _result("rejection", problems, figures)


@dataclass(frozen=True, slots=True)
class FaultRun:
    """What the probe did in the deadline → fault → reset sequence."""

    last_stamp_ns: int  # stamp of the last valid command before stopping
    last_U: Array  # that command (configuration order)
    max_missed: int
    max_missed_source: str
    ignored_sent: bool  # a valid command was sent in fault
    reset_success: bool | None  # None: the service was not found
    reset_message: str


def _trailing_misses(rec: Recording, last_stamp_ns: int, joints: Sequence[str],
                     limit: Array) -> int:  # fmt: skip
    """Consecutive missed deadlines up to the sample stamped ``last_stamp_ns``: samples that do
    not apply the command computed from the sample before them."""
    seen: set[int] = set()
    ms = []
    for m in rec.motor:
        if m.stamp_ns not in seen and m.stamp_ns <= last_stamp_ns:
            seen.add(m.stamp_ns)
            ms.append(m)
    eff = _columns(ms, joints, "effort")
    count = 0
    for i in range(len(ms) - 1, 0, -1):
        cmd = rec.sent.get(ms[i - 1].stamp_ns)
        if cmd is not None and _same(eff[i], np.clip(cmd, -limit, limit)):
            break
        count += 1
    return count


def _skipped_periods(stamps: Sequence[int]) -> int:
    """Sample periods with no sample between consecutive ``stamps`` (the median gap is the
    period): the deadlines a late tick of the arm's loop skipped."""
    if len(stamps) < 3:
        return 0
    gaps = np.diff(np.asarray(stamps, dtype=np.int64))
    period = float(np.median(gaps))
    if period <= 0:
        return 0
    return int(np.sum(np.maximum(np.rint(gaps / period) - 1, 0)))


def check_fault(rec: Recording, joints: Sequence[str], limit: Array, run: FaultRun) -> CheckResult:
    """Missed deadlines → fault after max_missed_commands, brakes, commands ignored, reset."""
    problems = []
    fault_phase, reset_phase = rec.phase("fault"), rec.phase("reset")
    ms = [m for m in _fresh(rec.motor, fault_phase) if m.stamp_ns > run.last_stamp_ns]
    eff = _columns(ms, joints, "effort")
    nonzero = [bool(np.any(e != 0.0)) for e in eff]
    n_applied = nonzero.index(False) if False in nonzero else len(nonzero)
    # misses already counted when the commands stopped (late commands just before) shorten it
    late = _trailing_misses(rec, run.last_stamp_ns, joints, limit)
    # periods a late tick skipped count as missed deadlines too (no sample published for them)
    late += _skipped_periods([m.stamp_ns for m in ms[: n_applied + 1]])
    expected = range(max(1, run.max_missed - late), run.max_missed + 2)
    held_in_fault = rec.sim_time and n_applied == len(ms) and n_applied in expected
    if not ms:
        problems.append("no samples after the commands stopped")
    elif n_applied == len(ms) and not held_in_fault:
        problems.append(f"U still applied {n_applied} samples after the commands stopped "
                        "(no brakes)")  # fmt: skip
    elif n_applied not in expected:
        problems.append(f"{n_applied} samples with the held command before the brakes, expected "
                        f"{expected[0]}..{expected[-1]}")  # fmt: skip
    else:
        held = eff[:n_applied]
        if not all(_same(h, np.clip(run.last_U, -limit, limit)) or _same(h, held[0])
                   for h in held):  # fmt: skip
            problems.append("the samples before the brakes do not hold the last command")
    braked = ms[n_applied:]
    zero, vmax, _, emax = _braked(braked, joints)
    if braked and not zero:
        problems.append(f"motor_states effort {emax:.3g} N m after the fault (brakes: 0; a "
                        "command in fault must be ignored)")  # fmt: skip
    if braked and vmax > BRAKE_VELOCITY_TOL:
        problems.append(f"|θ̇| up to {vmax:.3g} rad/s after the fault (brakes)")
    fault_states = _statuses(rec, fault_phase)
    at_fault = next((s for s in fault_states if s.get("state") == contract.FAULT), None)
    if at_fault is None:
        problems.append("diagnostics never reported state 'fault'")
    else:
        cm = _counter(at_fault, "consecutive_missed")
        if cm is not None and cm != run.max_missed:
            problems.append(f"consecutive_missed {cm} at the fault, expected {run.max_missed}")
        later = fault_states[fault_states.index(at_fault):]
        left = sorted({str(s.get("state")) for s in later} - {contract.FAULT})
        if left:
            problems.append(f"state {left} before reset_fault (a command in fault must be "
                            "ignored)")  # fmt: skip
    if run.reset_success is None:
        problems.append(f"service {contract.RESET_FAULT} not found")
    elif not run.reset_success:
        problems.append(f"{contract.RESET_FAULT} refused: {run.reset_message!r}")
    after = _statuses(rec, reset_phase)
    if not any(s.get("state") == contract.WAITING for s in after):
        problems.append("no diagnostics state 'waiting' after reset_fault")
    after_reset = _fresh(rec.motor, reset_phase)
    zero_r, vmax_r, _, _ = _braked(after_reset, joints)
    if after_reset and (not zero_r or vmax_r > BRAKE_VELOCITY_TOL):
        problems.append("brakes not engaged in waiting after the reset")
    reason = at_fault.get("fault_reason", "") if at_fault else ""
    brakes = ("no step in fault (sim time: the arm holds its sample)" if held_in_fault else
              f"then brakes on {len(braked)} samples (effort 0, max |θ̇| {vmax:.2g} rad/s)")
    figures = (f"held U on {n_applied} samples (max_missed_commands {run.max_missed}, "
               f"{run.max_missed_source}{f', {late} misses before the stop' if late else ''}), "
               f"{brakes}"
               f"{', a command in fault ignored' if run.ignored_sent else ''}"
               f"; fault_reason {reason!r}; reset_fault: {run.reset_message!r} -> waiting")
    return _result("fault", problems, figures)


# --- the hold law ---------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class HoldLaw:
    """U = U_ff + K_p (θ̄ − θ) − K_d θ̇, the PD part clipped to ±10 % of torque_limit."""

    theta_bar: Array
    U_ff: Array
    K_p: Array
    K_d: Array
    pd_limit: Array

    def __call__(self, theta: Array, dtheta: Array) -> Array:
        pd = self.K_p * (self.theta_bar - theta) - self.K_d * dtheta
        return self.U_ff + np.clip(pd, -self.pd_limit, self.pd_limit)


def hold_law(model: ArmModel, theta_bar: Array) -> HoldLaw:
    """Hold the motors at θ̄ with gravity compensation: the links rest at q̄ = θ̄ − K⁻¹G(q̄)
    (fixed point, K ≫ ∂G/∂q), U_ff = G(q̄); K_p = max(20, 5 ‖∂G/∂q‖) N m/rad per joint (above
    the gravity gradient, far below K), K_d = 2 √(K_p J) (the motor mode critically damped)."""
    theta_bar = np.asarray(theta_bar, dtype=float)
    q = theta_bar.copy()
    for _ in range(100):
        q_new = theta_bar - model.K_inv @ model.G(q)
        if np.max(np.abs(q_new - q)) < 1e-14:
            q = q_new
            break
        q = q_new
    eps = 1e-6
    n = model.n
    dG = np.column_stack([(model.G(q + eps * e) - model.G(q - eps * e)) / (2 * eps)
                          for e in np.eye(n)])  # fmt: skip
    kp = max(20.0, 5.0 * float(np.linalg.norm(dG, 2)))
    K_p = np.full(n, kp)
    K_d = 2.0 * np.sqrt(K_p * np.diag(model.J))
    return HoldLaw(theta_bar, model.G(q), K_p, K_d, 0.1 * np.asarray(model.torque_limit))


# --- the probe (ROS) ------------------------------------------------------------------------------
MALFORMED = (
    "nan",
    "wrong_size",
    "unknown_name",
    "duplicate_name",
    "missing_name",
    "position",
    "velocity",
    "stale_stamp",
)


@dataclass(frozen=True, slots=True)
class Settings:
    duration: float = 2.0
    namespace: str = ""
    allow_faults: bool = False
    timeout: float = 10.0
    rate_tolerance: float = 0.1
    effort_tolerance: float = 0.01
    qos_reliability: str = contract.QOS_RELIABLE
    rate_hz: float = NOMINAL_RATE_HZ


class _AbortError(Exception):
    """Stop the sequence: the arm is not in a state the check can go on from."""


class _UnexpectedFaultError(Exception):
    """The arm latched a fault the check did not provoke."""


class _Probe:
    """Subscribes to the arm, commands it, calls reset_fault; fills a Recording."""

    def __init__(self, settings: Settings, joints: Sequence[str], model: ArmModel) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import WrenchStamped
        from rclpy.experimental import EventsExecutor
        from rclpy.serialization import deserialize_message
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from std_srvs.srv import Trigger

        from flexjoint_common.ros import io as ros_io
        from flexjoint_common.ros.events import drop_event_handlers

        self.ros_io = ros_io
        self.JointState = JointState
        self.Trigger = Trigger
        self.settings = settings
        self.joints = list(joints)
        self.model = model
        self.limit = np.asarray(model.torque_limit, dtype=float)
        self.rec = Recording()
        if settings.namespace:  # refused before rcl builds a node (which would warn)
            from rclpy.validate_namespace import validate_namespace

            ns = settings.namespace
            validate_namespace(ns if ns.startswith("/") else "/" + ns)
        self.node = rclpy.create_node("check_driver", namespace=settings.namespace)
        qos = ros_io.contract_qos(settings.qos_reliability)
        deep = ros_io.contract_qos(settings.qos_reliability)
        deep.depth = 10_000  # keep every sample even if this process lags
        n = self.node
        perf = time.perf_counter_ns
        # raw subscriptions, decoded after the run: the 1 kHz path stays cheap, so that the
        # commands meet their deadlines; only motor_states (which the commands need) and the
        # 1 Hz diagnostics are deserialized on arrival
        self.raw: dict[str, list[tuple[int, bytes]]] = {
            contract.JOINT_STATES: [], contract.CONSTRAINT_STATES: [],
            contract.CONTACT_WRENCH: [], contract.CLOCK: [],
        }  # fmt: skip
        for topic, msg_type in ((contract.JOINT_STATES, JointState),
                                (contract.CONSTRAINT_STATES, JointState),
                                (contract.CONTACT_WRENCH, WrenchStamped),
                                (contract.CLOCK, Clock)):  # fmt: skip
            store = self.raw[topic].append
            n.create_subscription(msg_type, topic, lambda d, store=store: store((perf(), d)),
                                  deep, raw=True)  # fmt: skip
        self._types = {contract.JOINT_STATES: JointState, contract.CONSTRAINT_STATES: JointState,
                       contract.CONTACT_WRENCH: WrenchStamped, contract.CLOCK: Clock}
        n.create_subscription(JointState, contract.MOTOR_STATES, self._on_motor, deep, raw=True)
        n.create_subscription(DiagnosticArray, contract.DIAGNOSTICS, self._on_diag, deep)
        self._deserialize = deserialize_message
        self._joint_tuple = tuple(self.joints)
        self._status: dict[str, str] | None = None
        self.pub = n.create_publisher(JointState, contract.MOTOR_COMMAND, qos)
        self.reset_client = n.create_client(Trigger, contract.RESET_FAULT)
        drop_event_handlers(n)  # no QoS event reaches the events executor (ros.events)
        self.executor = EventsExecutor()
        self.executor.add_node(n)
        self.command = ros_io.CommandMessage(self.joints)
        self.law: HoldLaw | None = None
        self.commanding = False
        self.expect_fault = False
        self.schedule: list[tuple[str, Any]] = []  # per-step injections
        self.saturated: list[tuple[int, Array]] = []
        self.malformed_sent: list[str] = []
        self.last_stamp_ns = -1
        self.last_U = np.zeros(len(self.joints))

    # -- the control loop (motor_states callback) ------------------------------------------------
    def _on_diag(self, msg: Any) -> None:
        status = self.ros_io.status_from_diagnostics(msg)
        self.rec.diag.append(DiagMsg(time.perf_counter_ns(), status))
        if status is not None:
            self._status = status

    def _on_motor(self, data: bytes) -> None:
        t = time.perf_counter_ns()
        try:
            msg = self._deserialize(data, self.JointState)
        except Exception:  # bytes that are no JointState: the units check reports the gap
            self.rec.notes.append("undecodable motor_states message")
            return
        m = StateMsg(t, self.ros_io.stamp_ns_of(msg), tuple(msg.name), tuple(msg.position),
                     tuple(msg.velocity), tuple(msg.effort))  # fmt: skip
        self.rec.motor.append(m)
        if not self.commanding or self.law is None or m.stamp_ns <= self.last_stamp_ns:
            return  # not commanding, or a re-publication of a held sample
        if m.name == self._joint_tuple and len(m.position) == len(m.velocity) == len(m.name):
            theta, dtheta = np.array(m.position), np.array(m.velocity)
        else:
            theta = _columns([m], self.joints, "position")[0]
            dtheta = _columns([m], self.joints, "velocity")[0]
        if not (np.all(np.isfinite(theta)) and np.all(np.isfinite(dtheta))):
            return
        U = self.law(theta, dtheta)
        action = self.schedule.pop(0) if self.schedule else None
        if action is not None and action[0] == "saturate":
            i, sign = action[1]
            U = U.copy()
            U[i] = sign * SATURATION_FACTOR * self.limit[i]
            self.saturated.append((m.stamp_ns, U))
        self.pub.publish(self.command.fill(U, m.stamp_ns))
        self.rec.published.append(time.perf_counter_ns())
        self.rec.sent[m.stamp_ns] = U
        self.last_stamp_ns, self.last_U = m.stamp_ns, U
        if action is not None and action[0] == "malformed":
            self._send_malformed(action[1], U, m.stamp_ns)

    def _send_malformed(self, kind: str, U: Array, stamp_ns: int) -> None:
        """A command the arm must reject; its values (U + a marker) are safe if it does not."""
        j = self.joints
        v = (U + 0.01 * (1 + MALFORMED.index(kind))).tolist()
        msg = self.JointState(name=list(j), effort=v)
        if kind == "nan":
            msg.effort = [math.nan, *v[1:]]
        elif kind == "wrong_size":
            msg.effort = v[:-1] if len(v) > 1 else [*v, 0.0]
        elif kind == "unknown_name":
            msg.name = [*j[:-1], "not_a_joint_of_this_arm"]
        elif kind == "duplicate_name":
            msg.name = [*j[:-1], j[0]] if len(j) > 1 else [j[0], j[0]]
            msg.effort = v if len(j) > 1 else [*v, *v]
        elif kind == "missing_name":
            msg.name, msg.effort = list(j[:-1]), v[:-1]
        elif kind == "position":
            msg.position = [0.0] * len(j)
        elif kind == "velocity":
            msg.velocity = [0.0] * len(j)
        older = [s.stamp_ns for s in self.rec.motor[-6:-1]]
        stale = older[0] if kind == "stale_stamp" and older else stamp_ns
        if kind == "stale_stamp" and stale >= stamp_ns:
            stale = stamp_ns - 1
        msg.header.stamp = self.ros_io.ns_to_time(stale)
        self.pub.publish(msg)
        self.rec.published.append(time.perf_counter_ns())
        self.malformed_sent.append(kind)

    # -- spinning --------------------------------------------------------------------------------
    def state(self) -> str | None:
        return None if self._status is None else self._status.get("state")

    def decode(self) -> None:
        """Fill the recording's joint_states, constraint_states, contact_wrench and clock."""
        stamp_of, rec = self.ros_io.stamp_ns_of, self.rec

        def messages(topic: str) -> list[tuple[int, Any]]:
            out = []
            for t, data in self.raw[topic]:
                try:
                    out.append((t, self._deserialize(data, self._types[topic])))
                except Exception:
                    rec.notes.append(f"undecodable {topic} message")
            return out

        for topic, target in ((contract.JOINT_STATES, rec.joint),
                              (contract.CONSTRAINT_STATES, rec.constraint)):  # fmt: skip
            target[:] = [StateMsg(t, stamp_of(m), tuple(m.name), tuple(m.position),
                                  tuple(m.velocity), tuple(m.effort))
                         for t, m in messages(topic)]  # fmt: skip
        rec.wrench[:] = [WrenchMsg(t, stamp_of(m), m.header.frame_id,
                                   (m.wrench.force.x, m.wrench.force.y, m.wrench.force.z))
                         for t, m in messages(contract.CONTACT_WRENCH)]  # fmt: skip
        rec.clock[:] = [self.ros_io.time_to_ns(m.clock) for _, m in messages(contract.CLOCK)]

    def _spin(self) -> None:
        if STOP:  # SIGINT / SIGTERM (flexjoint_common.ros.signals)
            raise KeyboardInterrupt
        self.executor.spin_once(timeout_sec=0.01)
        if self.commanding and not self.expect_fault and self.state() == contract.FAULT:
            self.commanding = False
            raise _UnexpectedFaultError(self._fault_reason())

    def _fault_reason(self) -> str:
        return "" if self._status is None else self._status.get("fault_reason", "")

    def spin_until(self, pred: Callable[[], Any], timeout: float | None = None) -> Any:
        end = time.monotonic() + (self.settings.timeout if timeout is None else timeout)
        while time.monotonic() < end:
            value = pred()
            if value:
                return value
            self._spin()
        return pred()

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self._spin()

    def begin(self, name: str) -> int:
        now = time.perf_counter_ns()
        if self.rec.phases and self.rec.phases[-1].end_ns == -1:
            self.end()
        self.rec.phases.append(ProbeSpan(name, now, -1))
        return now

    def end(self) -> None:
        p = self.rec.phases[-1]
        self.rec.phases[-1] = ProbeSpan(p.name, p.start_ns, time.perf_counter_ns())

    def diag_after(self, t_ns: int, pred: Callable[[dict[str, str]], bool],
                   timeout: float | None = None) -> dict[str, str] | None:  # fmt: skip
        def found() -> dict[str, str] | None:
            return next((d.status for d in reversed(self.rec.diag)
                         if d.recv_ns >= t_ns and d.status is not None and pred(d.status)),
                        None)  # fmt: skip

        return self.spin_until(found, timeout)

    def reset_fault(self) -> tuple[bool | None, str]:
        if not self.spin_until(self.reset_client.service_is_ready):
            return None, f"service {contract.RESET_FAULT} not available"
        future = self.reset_client.call_async(self.Trigger.Request())
        self.spin_until(future.done)
        if not future.done():
            return None, f"{contract.RESET_FAULT}: no response"
        r = future.result()
        return bool(r.success), str(r.message)

    def close(self) -> None:
        self.commanding = False
        self.executor.shutdown()
        self.node.destroy_node()


def _max_missed(rec: Recording, config: Path) -> tuple[int, str]:
    for st in reversed(_statuses(rec)):
        value = _counter(st, "max_missed_commands")
        if value is not None and value >= 1:
            return value, "from diagnostics"
    try:
        sim = read_param_file(config).get("simulator") or {}
        value = sim.get("max_missed_commands") if isinstance(sim, dict) else None
        if isinstance(value, int) and not isinstance(value, bool) and value >= 1:
            return value, "from the configuration"
    except ConfigError:
        pass
    return DEFAULT_MAX_MISSED, "the contract's default"


class _Sequence:
    """The steps of a check run, on one probe."""

    def __init__(self, probe: _Probe, config: Path, out: Callable[[str], None]) -> None:
        self.p = probe
        self.config = config
        self.out = out
        self.fault_run: FaultRun | None = None
        self.recoveries = 0  # unexpected faults reset (--allow-faults)

    def connect(self) -> None:
        p, rec = self.p, self.p.rec

        def ready() -> bool:
            states = [p.rec.motor] + [p.raw[t] for t in (contract.JOINT_STATES,
                                                          contract.CONSTRAINT_STATES,
                                                          contract.CONTACT_WRENCH)]  # fmt: skip
            return (min(map(len, states)) >= 2 and bool(rec.diag)
                    and p.pub.get_subscription_count() > 0)

        if not p.spin_until(ready):
            ns = p.node.get_namespace()
            raise _AbortError(
                f"no arm in namespace {ns!r} within {p.settings.timeout:g} s: received "
                f"{len(p.raw[contract.JOINT_STATES])} joint_states, {len(rec.motor)} "
                f"motor_states, {len(p.raw[contract.CONSTRAINT_STATES])} constraint_states, "
                f"{len(p.raw[contract.CONTACT_WRENCH])} contact_wrench, "
                f"{len(rec.diag)} diagnostics; motor_command subscribers "
                f"{p.pub.get_subscription_count()} (is the arm up, same ROS_DOMAIN_ID?)"
            )
        others = p.node.count_publishers(contract.MOTOR_COMMAND) - 1
        if others > 0:
            raise _AbortError(f"the arm is not idle: {others} other publisher(s) on "
                              "motor_command (stop the controller first)")  # fmt: skip
        # the arm must also publish its joints: commands are built from its motor_states
        if sorted(rec.motor[-1].name) != sorted(p.joints):
            raise _AbortError(f"motor_states joints {_fmt_names(rec.motor[-1].name)} are not "
                              f"the configuration's {_fmt_names(p.joints)}: cannot command the "
                              "arm")  # fmt: skip

    def start_state(self) -> None:
        p = self.p
        state = p.state()
        if state == contract.RUNNING:
            raise _AbortError("the arm is running (commanded by someone else?): the check needs "
                              "an idle arm in waiting")  # fmt: skip
        if state == contract.FAULT:
            reason = p._fault_reason()
            if not p.settings.allow_faults:
                raise _AbortError(f"the arm is in fault at the start ({reason!r}): call "
                                  f"{contract.RESET_FAULT}, or pass --allow-faults")  # fmt: skip
            self._reset_unexpected(f"waiting: found in fault at the start ({reason!r})")

    def _reset_unexpected(self, note: str) -> None:
        p = self.p
        t = time.perf_counter_ns()
        ok, message = p.reset_fault()
        p.rec.notes.append(f"{note}, reset: {message!r}")
        if not ok or p.diag_after(t, lambda s: s.get("state") == contract.WAITING) is None:
            raise _AbortError(f"{note}; {contract.RESET_FAULT} did not bring it back to "
                              f"waiting ({message!r})")  # fmt: skip

    def waiting(self) -> None:
        p = self.p
        p.begin("waiting")
        p.spin_for(WAITING_S)
        p.end()

    def start_running(self, name: str, seconds: float) -> None:
        p = self.p
        theta = _columns([p.rec.motor[-1]], p.joints, "position")[0]
        p.law = hold_law(p.model, theta)
        t = p.begin(name)
        p.commanding = True
        if p.diag_after(t, lambda s: s.get("state") == contract.RUNNING) is None:
            raise _AbortError("the arm did not report 'running' after valid commands")
        p.spin_for(seconds)

    def running(self) -> None:
        self.start_running("running", self.p.settings.duration)
        self.p.end()

    def inject(self) -> None:
        p = self.p
        p.saturated.clear()  # (again after an unexpected fault: counted from here)
        p.malformed_sent.clear()
        p.begin("saturation")
        for i in range(len(p.joints)):
            for _ in range(5):  # a late saturated command may be superseded before a tick
                t = time.perf_counter_ns()
                p.schedule += [("saturate", (i, 1.0)), ("saturate", (i, -1.0))]
                p.schedule += [("hold", None)] * 5
                p.spin_until(lambda: not p.schedule, timeout=5.0)
                p.spin_for(0.01)
                values = [m.effort[m.name.index(p.joints[i])] for m in p.rec.motor
                          if m.recv_ns >= t and p.joints[i] in m.name]  # fmt: skip
                lim = p.limit[i]
                if all(any(abs(v - sign * lim) <= SAME_TOL * (1 + lim) for v in values)
                       for sign in (1.0, -1.0)):  # fmt: skip
                    break
        p.spin_for(0.04)
        p.begin("rejection")
        t = time.perf_counter_ns()
        p.schedule += [("malformed", kind) for kind in MALFORMED]
        p.spin_until(lambda: not p.schedule, timeout=5.0)
        p.spin_for(0.05)
        # a status counting everything (the arm publishes diagnostics at >= 1 Hz)
        s0 = [d.status for d in p.rec.diag if d.status is not None and d.recv_ns < t]
        base = _counter(s0[-1], "commands_rejected") if s0 else None
        if base is not None:
            p.diag_after(t, lambda s: (_counter(s, "commands_rejected") or 0) >= base
                         + len(MALFORMED), timeout=3.0)  # fmt: skip
        else:
            p.spin_for(1.2)
        p.end()

    def fault(self) -> None:
        p = self.p
        t = p.begin("fault")
        p.expect_fault = True
        p.commanding = False
        last_stamp, last_U = p.last_stamp_ns, p.last_U
        if p.diag_after(t, lambda s: s.get("state") == contract.FAULT, timeout=5.0) is None:
            p.spin_for(0.1)
        p.spin_for(AFTER_FAULT_S)
        ignored = False
        if p.state() == contract.FAULT and p.rec.motor:
            stamp = p.rec.motor[-1].stamp_ns
            U = p.law(*(_columns([p.rec.motor[-1]], p.joints, f)[0]
                        for f in ("position", "velocity"))) if p.law else p.last_U  # fmt: skip
            p.pub.publish(p.command.fill(U, stamp))
            p.rec.published.append(time.perf_counter_ns())
            ignored = True
            p.spin_for(AFTER_IGNORED_S)
        max_missed, source = _max_missed(p.rec, self.config)
        p.begin("reset")
        t = time.perf_counter_ns()
        ok, message = p.reset_fault()
        if ok:
            p.diag_after(t, lambda s: s.get("state") == contract.WAITING, timeout=3.0)
        p.spin_for(AFTER_RESET_S)
        p.end()
        p.expect_fault = False
        self.fault_run = FaultRun(last_stamp, last_U, max_missed, source, ignored, ok, message)

    def run(self) -> None:
        self.connect()
        self.start_state()
        self.waiting()
        self._guarded("running", self.running)
        self._guarded("running", self.inject)
        self.fault()

    def _guarded(self, label: str, step: Callable[[], None]) -> None:
        """Run ``step``; on a fault it did not provoke, fail, or with --allow-faults reset it
        and run the step again (from running again), up to MAX_RECOVERIES times in all."""
        p = self.p
        retry = False
        while True:
            try:
                if retry:
                    self.start_running("running", 0.3)
                    p.end()
                step()
                return
            except _UnexpectedFaultError as exc:
                p.end()
                note = f"{label}: unexpected fault ({exc})"
                if not p.settings.allow_faults:
                    p.rec.notes.append(note)
                    hint = "pass --allow-faults to reset it and go on"
                    raise _AbortError(f"{note}; {hint}") from None
                if self.recoveries >= MAX_RECOVERIES:
                    raise _AbortError(f"{note}, after {self.recoveries} resets already") from None
            self.recoveries += 1
            self._reset_unexpected(note)
            retry = True


def evaluate(rec: Recording, model: ArmModel, constraints: HalfPlaneSet, settings: Settings,
             saturated: Sequence[tuple[int, Array]], malformed: Sequence[str],
             fault_run: FaultRun | None) -> list[CheckResult]:  # fmt: skip
    """Every check on a recording."""
    joints = list(model.joint_names)
    limit = np.asarray(model.torque_limit, dtype=float)
    results = [
        check_names(rec, joints, constraints.names),
        check_rates(rec, settings.rate_tolerance, settings.rate_hz),
        check_stamps(rec),
        check_units(rec, model, constraints, settings.effort_tolerance),
        check_diagnostics(rec),
        check_waiting(rec, joints),
        check_commands(rec, joints, limit),
        check_saturation(rec, joints, limit, saturated),
        check_rejection(rec, joints, limit, malformed),
    ]
    if fault_run is None:
        results.append(CheckResult("fault", False, "not run"))
    else:
        results.append(check_fault(rec, joints, limit, fault_run))
    return results


# --- entry point ----------------------------------------------------------------------------------
def add_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of ``flexjoint check-driver``."""
    p.description = (
        "Conformance check of a live arm (simulator or hardware driver) against CONTRACT.md. "
        "The arm must be up and otherwise idle (no controller, no other motor_command "
        "publisher, state waiting): the check commands it itself with small torques (gravity "
        "compensation and a weak PD holding the motors), one ±torque_limit doublet per joint "
        "for the saturation check, stops commanding to latch the fault on purpose (brakes), "
        "then calls reset_fault, leaving the arm in waiting. One PASS/FAIL line per check; "
        "exit 0 only if all pass."
    )
    p.add_argument("--duration", type=float, default=2.0, metavar="S",
                   help="seconds of commanded running for the rate/command checks (default 2)")
    p.add_argument("--namespace", default="", metavar="NS",
                   help="the arm's namespace (default: none, /joint_states ...)")
    p.add_argument("--config", type=Path, default=None,
                   help="the arm's parameter file: joints, K, limits, constraints (default: the "
                   "shipped config/paper.yaml)")
    p.add_argument("--allow-faults", action="store_true",
                   help="tolerate faults the check did not provoke (found at the start, or "
                   "latched while it commands, e.g. this process missed deadlines): reset them "
                   "and go on instead of failing")
    p.add_argument("--timeout", type=float, default=10.0, metavar="S",
                   help="liveness timeout for the arm to show up and to answer (default 10)")
    p.add_argument("--rate", type=float, default=NOMINAL_RATE_HZ, metavar="HZ",
                   help="the arm's sample rate (default: the contract's 1000; e.g. 500 for a "
                   "UR-class arm)")
    p.add_argument("--rate-tolerance", type=float, default=0.1, metavar="F",
                   help="accepted relative deviation from --rate (default 0.1)")
    p.add_argument("--effort-tolerance", type=float, default=0.01, metavar="NM",
                   help="|joint_states effort − K(θ − q)| accepted, plus 1 %% (default 0.01 N m)")
    p.add_argument("--qos-reliability", choices=contract.QOS_RELIABILITY_CHOICES,
                   default=contract.QOS_RELIABLE, help="QoS reliability of the arm's topics")


def run(args: argparse.Namespace, out: Callable[[str], None] = print) -> int:
    """Run the check (``flexjoint check-driver``); 0 if every check passes, 1 otherwise, 128 + N
    when interrupted by signal N (130 SIGINT, 143 SIGTERM: from now on, even while rclpy is
    still being imported)."""
    STOP.install()
    for name, value, ok in (
        ("--duration", args.duration, args.duration > 0),
        ("--timeout", args.timeout, args.timeout > 0),
        ("--rate", args.rate, args.rate > 0),
        ("--rate-tolerance", args.rate_tolerance, 0 < args.rate_tolerance < 1),
        ("--effort-tolerance", args.effort_tolerance, args.effort_tolerance >= 0),
    ):
        if not (math.isfinite(value) and ok):
            raise ConfigError(name, f"out of range: {value:g}")
    config = args.config if args.config is not None else default_config_path()
    sections = load_sections(config, {"arm": ArmParams, "constraints": ConstraintSetParams})
    model = build_model(sections["arm"])
    constraints = HalfPlaneSet.from_params(sections["constraints"])
    settings = Settings(args.duration, args.namespace, args.allow_faults, args.timeout,
                        args.rate_tolerance, args.effort_tolerance, args.qos_reliability,
                        args.rate)

    import rclpy
    from rclpy.exceptions import NameValidationException
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    from flexjoint_common.ros.env import TOOL_DEFAULTS, apply_defaults

    # this machine only unless the environment says otherwise (ROS_AUTOMATIC_DISCOVERY_RANGE,
    # ROS_STATIC_PEERS: README, "Running across machines"), synchronous publication (ros_env)
    apply_defaults(TOOL_DEFAULTS)
    # SIGINT / SIGTERM only set STOP, which the spin loop turns into KeyboardInterrupt: rclpy's
    # own handlers shut the context down under a running sequence, which then went on
    rclpy.init(args=["check_driver"], signal_handler_options=SignalHandlerOptions.NO)
    probe = None
    interrupted = False
    try:
        try:
            probe = _Probe(settings, model.joint_names, model)
        except (ValueError, NameValidationException) as exc:  # an invalid namespace
            raise ConfigError("--namespace", str(exc).splitlines()[0]) from None
        ns = probe.node.get_namespace()
        out(f"check-driver: arm in namespace {ns!r}, configuration {config}, joints "
            f"{_fmt_names(model.joint_names)}, constraints {_fmt_names(constraints.names)}")
        seq = _Sequence(probe, config, out)
        aborted = ""
        gc.disable()  # no collector pauses in the 1 kHz command loop (the run is seconds long)
        try:
            seq.run()
        except _AbortError as exc:
            aborted = str(exc)
        finally:
            probe.commanding = False
            gc.enable()
            if probe.rec.phases and probe.rec.phases[-1].end_ns == -1:
                probe.end()  # a step cut short: its phase ends now
        probe.decode()
        rec = probe.rec
        if rec.sim_time:
            out("check-driver: the arm publishes /clock with its stamps: sim time")
        results = evaluate(rec, model, constraints, settings, probe.saturated,
                           probe.malformed_sent, seq.fault_run)  # fmt: skip
        if aborted:
            results.insert(0, CheckResult("sequence", False, aborted))
    except (KeyboardInterrupt, ExternalShutdownException):
        interrupted = True
        results = []
    finally:
        if probe is not None:
            probe.close()
        rclpy.try_shutdown()
    if interrupted:
        out("check-driver: interrupted (the arm latches its fault: brakes on)")
        return 128 + (STOP.signum or signal.SIGINT)
    for r in results:
        out(r.line())
    failed = [r.name for r in results if not r.passed]
    out(f"check-driver: {len(results) - len(failed)}/{len(results)} checks passed"
        + (f"; failed: {', '.join(failed)}" if failed else ""))
    sys.stdout.flush()
    return 1 if failed else 0
