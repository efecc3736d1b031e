"""``flexjoint check-driver``: every check passes on the simulator, and each one catches its fault.

The analysis is pure (synthetic recordings below, no ROS); the live tests run the check against
the simulator over DDS, each in its own ROS domain (conftest ``ros_domain_id``), on localhost.
"""

from __future__ import annotations

import dataclasses
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flexjoint_common import contract
from flexjoint_common.config import ArmParams, ConstraintSetParams, load_sections
from flexjoint_common.constraints import HalfPlaneSet
from flexjoint_common.model import build_model
from flexjoint_tools import check_driver as cd
from flexjoint_tools.check_driver import (
    DiagMsg,
    ProbeSpan,
    Recording,
    StateMsg,
    WrenchMsg,
)

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "config" / "paper.yaml"
LIVENESS = 60.0  # s: generous, never a timing assertion
H_NS = 1_000_000
T0 = 5_000_000_000  # first stamp [ns]
CHECKS = ("names", "rates", "stamps", "units", "diagnostics", "waiting", "commands",
          "saturation", "rejection", "fault")  # fmt: skip

_SECTIONS = load_sections(PAPER, {"arm": ArmParams, "constraints": ConstraintSetParams})
MODEL = build_model(_SECTIONS["arm"])
HP = HalfPlaneSet.from_params(_SECTIONS["constraints"])
JOINTS = MODEL.joint_names
CONS = HP.names


def _status(state: str = "waiting", **extra: str) -> dict[str, str]:
    st = {k: "0" for k in contract.DIAGNOSTIC_KEYS}
    st.update(state=state, fault_reason="", rate_hz="1000")
    st.update(extra)
    return st


def synthetic(n: int = 1500, *, theta: tuple[float, float] = (1.5, -0.9)) -> Recording:
    """An arm at rest in waiting, published as the contract says, 1 kHz, statuses at 2 Hz."""
    th = np.array(theta)
    q = th.copy()
    for _ in range(50):
        q = th - MODEL.K_inv @ MODEL.G(q)
    tau = MODEL.K @ (th - q)
    gap = HP.gap(MODEL, q)
    rec = Recording()
    for k in range(n):
        s = T0 + k * H_NS
        rec.joint.append(StateMsg(s, s, JOINTS, tuple(q), (0.0, 0.0), tuple(tau)))
        rec.motor.append(StateMsg(s, s, JOINTS, tuple(th), (0.0, 0.0), (0.0, 0.0)))
        rec.constraint.append(StateMsg(s, s, CONS, tuple(gap), (0.0, 0.0), (0.0, 0.0)))
        rec.wrench.append(WrenchMsg(s, s, "world", (0.0, 0.0, 0.0)))
        if k % 500 == 0:
            rec.diag.append(DiagMsg(s, _status()))
    return rec


def replace(msgs: list, i: int, **fields) -> None:
    msgs[i] = dataclasses.replace(msgs[i], **fields)


def assert_fails(result: cd.CheckResult, *fragments: str) -> None:
    assert not result.passed, result.line()
    for f in fragments:
        assert f in result.detail, result.line()
    assert result.line().startswith(f"FAIL {result.name}: ")


# --- the pure checks on synthetic recordings ----------------------------------------------------
def test_a_conforming_recording_passes_the_stream_checks():
    rec = synthetic()
    results = [cd.check_names(rec, JOINTS, CONS), cd.check_rates(rec), cd.check_stamps(rec),
               cd.check_units(rec, MODEL, HP), cd.check_diagnostics(rec)]  # fmt: skip
    for r in results:
        assert r.passed, r.line()
    assert "1000.0 Hz by stamps, 1000.0 Hz by receive times" in results[1].detail
    assert "1500 steps with one stamp on all four topics" in results[2].detail


def test_names_wrong_order_across_topics_or_wrong_constraints():
    rec = synthetic()
    for i, m in enumerate(rec.motor):
        replace(rec.motor, i, name=m.name[::-1], position=m.position[::-1])
    assert_fails(cd.check_names(rec, JOINTS, CONS),
                 "joint_states order [joint1, joint2] != motor_states [joint2, joint1]")
    rec = synthetic()
    for i in range(len(rec.constraint)):
        replace(rec.constraint, i, name=("floor", "ceiling"))
    assert_fails(cd.check_names(rec, JOINTS, CONS), "[floor, ceiling] are not the configuration's")


def test_rates_from_stamps_and_receive_times():
    rec = synthetic()
    for msgs in (rec.joint, rec.motor, rec.constraint, rec.wrench):
        for i in range(len(msgs)):  # 500 Hz
            replace(msgs, i, stamp_ns=T0 + 2 * i * H_NS, recv_ns=T0 + 2 * i * H_NS)
    assert_fails(cd.check_rates(rec), "joint_states at 500.0 Hz by stamps",
                 "at 500.0 Hz by receive times")
    rec = synthetic()
    for msgs in (rec.joint, rec.motor, rec.constraint, rec.wrench):
        for i in range(len(msgs)):  # stamps fine, delivered at 800 Hz
            replace(msgs, i, recv_ns=T0 + i * 1_250_000)
    assert_fails(cd.check_rates(rec), "at 800.0 Hz by receive times")


def test_sim_time_rate_is_steps_per_sim_second_and_republications_are_tolerated():
    rec = synthetic()
    rec.clock = [m.stamp_ns for m in rec.joint]
    for msgs in (rec.joint, rec.motor, rec.constraint, rec.wrench):
        for i in range(len(msgs)):  # lockstep: the wall clock says nothing
            replace(msgs, i, recv_ns=T0 + i * 7_000_000)
        msgs[:0] = [msgs[0]] * 3  # sample 0 held and re-published while waiting
    rates, stamps = cd.check_rates(rec), cd.check_stamps(rec)
    assert rates.passed and "N/A (sim time" in rates.detail, rates.line()
    assert stamps.passed and "3 re-publications" in stamps.detail, stamps.line()
    rec.clock = []  # the same repeats without sim time: not allowed
    assert_fails(cd.check_stamps(rec), "3 repeated stamps")


def test_stamps_must_match_across_topics_and_increase():
    rec = synthetic()
    del rec.wrench[700]
    assert_fails(cd.check_stamps(rec), "1 steps whose stamp is not on all four topics")
    rec = synthetic()
    rec.joint[10], rec.joint[11] = rec.joint[11], rec.joint[10]
    assert_fails(cd.check_stamps(rec), "joint_states: 1 stamps go backwards")


@pytest.mark.parametrize(
    ("corrupt", "fragment"),
    [
        (lambda r: replace(r.joint, 9, effort=(2 * r.joint[9].effort[0], r.joint[9].effort[1])),
         "joint_states effort != K(θ − q)"),
        (lambda r: replace(r.motor, 3, velocity=(float("nan"), 0.0)), "motor_states: non-finite"),
        (lambda r: replace(r.constraint, 3, effort=(0.0,)), "sizes that differ from the names'"),
        (lambda r: replace(r.wrench, 5, frame_id="base_link"), "frame ['base_link', 'world']"),
        (lambda r: replace(r.constraint, 4, effort=(-1.0, 0.0)), "λ < 0"),
        (lambda r: replace(r.constraint, 4, effort=(5.0, 0.0)), "λ > 0 at a gap > 0.001 m"),
        (lambda r: replace(r.constraint, 4, position=tuple(1000 * g for g in
                                                           r.constraint[4].position)),
         "gaps != g(q)"),
        (lambda r: replace(r.wrench, 6, force=(3.0, 0.0, 0.0)), "force != Σ λᵢ nᵢ"),
    ],
    ids=["spring torque", "nan", "size", "frame", "negative force", "force at a distance",
         "gap in mm", "wrench"],
)  # fmt: skip
def test_units_and_sanity(corrupt, fragment):
    rec = synthetic()
    corrupt(rec)
    assert_fails(cd.check_units(rec, MODEL, HP), fragment)


def test_diagnostics_rate_keys_and_states():
    rec = synthetic()
    rec.diag[1] = DiagMsg(rec.diag[1].recv_ns, {k: v for k, v in _status().items()
                                                if k != "overruns"})  # fmt: skip
    assert_fails(cd.check_diagnostics(rec), "keys missing: overruns")
    rec = synthetic()
    rec.diag[2] = DiagMsg(rec.diag[2].recv_ns, _status("idle"))
    assert_fails(cd.check_diagnostics(rec), "state values ['idle']")
    rec = synthetic()
    rec.diag[2] = DiagMsg(rec.diag[2].recv_ns, _status(commands_missed="many"))
    assert_fails(cd.check_diagnostics(rec), "not numbers: commands_missed='many'")
    rec = synthetic(3000)
    rec.diag = [d for i, d in enumerate(rec.diag) if i in (0, 5)]  # 0.4 Hz
    assert_fails(cd.check_diagnostics(rec), "largest interval 2.50 s")
    rec = synthetic()
    rec.diag.append(DiagMsg(rec.diag[-1].recv_ns + 1, None))  # no status named "arm"
    assert_fails(cd.check_diagnostics(rec),
                 "1 arrays without a status named 'arm' or '<node>: arm'")  # fmt: skip


def _running(rec: Recording) -> None:
    """Turn the recording into waiting (first 300 samples) then running on sent commands."""
    rng = np.random.default_rng(1)
    rec.phases = [ProbeSpan("waiting", T0, T0 + 300 * H_NS), ProbeSpan("running", T0 + 300 * H_NS,
                                                                T0 + 10**12)]  # fmt: skip
    for i in range(300, len(rec.motor)):
        prev = rec.motor[i - 1].stamp_ns
        U = rng.normal(size=2)
        rec.sent[prev] = U
        replace(rec.motor, i, effort=tuple(U))
    rec.diag[-1] = DiagMsg(rec.diag[-1].recv_ns, _status("running"))


def test_commands_applied_on_time_or_held_and_nothing_else():
    rec = synthetic()
    _running(rec)
    limit = np.array([200.0, 200.0])
    ok = cd.check_commands(rec, JOINTS, limit)
    assert ok.passed and "with the command of the previous sample" in ok.detail, ok.line()
    assert cd.check_waiting(rec, JOINTS).passed
    # a late command: the arm holds the previous one (zero-order hold) - legal
    replace(rec.motor, 800, effort=rec.motor[799].effort)
    assert cd.check_commands(rec, JOINTS, limit).passed
    # a torque nobody sent
    replace(rec.motor, 900, effort=(0.123, 0.456))
    assert_fails(cd.check_commands(rec, JOINTS, limit), "1 samples apply a torque that is no "
                 "valid command sent")  # fmt: skip
    # brakes released while waiting
    rec = synthetic()
    _running(rec)
    replace(rec.motor, 100, effort=(0.5, 0.0))
    assert_fails(cd.check_waiting(rec, JOINTS), "effort 0.5 N m while waiting")


def _probe_run(*, saturates: bool = True, counts_saturated: bool = True,
               rejects: bool = True, counts_rejected: bool = True,
               stays_running: bool = True) -> tuple[Recording, np.ndarray, list, list[str]]:
    """A recording of the probe's running -> saturation -> rejection sequence (1 kHz, statuses
    at each phase's end), by a driver with the faults asked for; what was sent in each phase."""
    limit = np.array([200.0, 200.0])
    rec = synthetic(1500)
    rng = np.random.default_rng(2)
    bounds = {"running": (300, 900), "saturation": (900, 1200), "rejection": (1200, 1500)}
    rec.phases = [ProbeSpan("waiting", T0, T0 + 300 * H_NS)] + [
        ProbeSpan(name, T0 + a * H_NS, T0 + b * H_NS) for name, (a, b) in bounds.items()
    ]
    saturated: list[tuple[int, np.ndarray]] = []
    malformed = ["nan", "wrong_size", "unknown_name"]
    held = np.zeros(2)
    for i in range(300, 1500):
        prev = rec.motor[i - 1].stamp_ns
        if 900 <= i < 904:  # the doublet: +1.5 and -1.5 x limit on each joint
            U = SATURATION_DOUBLET[i - 900] * limit
            saturated.append((prev, U))
            applied = np.clip(U, -limit, limit) if saturates else U
        elif 1200 <= i < 1203:  # malformed: the arm must keep the last valid command
            applied = held if rejects else np.array([1e3, -1e3])
        else:
            U = rng.normal(size=2)
            applied = U
        if not (1200 <= i < 1203):
            rec.sent[prev] = U
            held = np.clip(U, -limit, limit)
        replace(rec.motor, i, effort=tuple(float(x) for x in applied))
    counters = {"commands_saturated": 0, "commands_rejected": 0}
    rec.diag = [DiagMsg(T0, _status("waiting", **{k: "0" for k in counters}))]
    for name, (_a, b) in bounds.items():
        if name == "saturation" and counts_saturated:
            counters["commands_saturated"] += len(saturated)
        if name == "rejection" and counts_rejected:
            counters["commands_rejected"] += len(malformed)
        state = "running" if stays_running or name != "rejection" else "fault"
        rec.diag.append(DiagMsg(T0 + (b - 1) * H_NS,
                                _status(state, **{k: str(v) for k, v in counters.items()})))
    return rec, limit, saturated, malformed


SATURATION_DOUBLET = np.array([[1.5, 1.5], [-1.5, -1.5], [1.5, -1.5], [-1.5, 1.5]])


@pytest.mark.parametrize(
    ("fault", "fragment"),
    [
        ({"saturates": False}, "beyond torque_limit"),
        ({"counts_saturated": False}, "commands_saturated +0, expected +4"),
    ],
    ids=["applies_beyond_the_limit", "does_not_count_saturations"],
)
def test_saturation_check_fails_on_a_driver_with_that_fault(fault, fragment):
    rec, limit, saturated, _ = _probe_run()
    assert cd.check_saturation(rec, JOINTS, limit, saturated).passed
    rec, limit, saturated, _malformed = _probe_run(**fault)
    assert_fails(cd.check_saturation(rec, JOINTS, limit, saturated), fragment)


@pytest.mark.parametrize(
    ("fault", "fragment"),
    [
        ({"rejects": False}, "apply a torque that is no valid command sent"),
        ({"counts_rejected": False}, "commands_rejected +0, expected +3"),
        ({"stays_running": False}, "diagnostics state ['fault'] (expected running)"),
    ],
    ids=["applies_malformed_commands", "does_not_count_rejections", "faults_on_bad_input"],
)
def test_rejection_check_fails_on_a_driver_with_that_fault(fault, fragment):
    rec, limit, _, malformed = _probe_run()
    assert cd.check_rejection(rec, JOINTS, limit, malformed).passed
    rec, limit, _saturated, malformed = _probe_run(**fault)
    assert_fails(cd.check_rejection(rec, JOINTS, limit, malformed), fragment)


def test_hold_law_holds_the_motors_with_gravity_compensation():
    law = cd.hold_law(MODEL, np.array([1.5, -0.9]))
    q = np.array([1.5, -0.9]) - MODEL.K_inv @ law.U_ff  # the links at rest there
    assert np.allclose(law.U_ff, MODEL.G(q), atol=1e-12)
    assert np.allclose(law(law.theta_bar, np.zeros(2)), law.U_ff)
    far = law(law.theta_bar + 1.0, np.zeros(2))  # the PD part is clipped: |U| stays small
    assert np.all(np.abs(far - law.U_ff) <= 0.1 * MODEL.torque_limit + 1e-12)


# --- live, against the simulator ----------------------------------------------------------------
def _sim(*params: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "flexjoint_sim.nodes.simulator", "--ros-args", "--params-file",
           str(PAPER)]  # fmt: skip
    for p in params:
        cmd += ["-p", p]
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)  # fmt: skip


def _check(*args: str, sim: subprocess.Popen | None = None) -> tuple[int, str]:
    proc = subprocess.run(
        [sys.executable, "-m", "flexjoint_tools.cli", "check-driver", *args],
        cwd=ROOT, capture_output=True, text=True, timeout=LIVENESS, env=dict(os.environ),
    )  # fmt: skip
    out = proc.stdout + proc.stderr
    if sim is not None:
        sim.send_signal(signal.SIGINT)
        sim_out, _ = sim.communicate(timeout=LIVENESS)
        assert sim.returncode == 0 and "Traceback" not in sim_out, sim_out
    return proc.returncode, out


def _lines(out: str) -> dict[str, str]:
    lines = {}
    for line in out.splitlines():
        status, _, rest = line.partition(" ")
        if status in ("PASS", "FAIL"):
            lines[rest.partition(":")[0]] = status
    return lines


def test_realtime_simulator_passes_every_check(ros_domain_id):
    # a loaded test machine makes the simulator and this Python check late now and then:
    # a wider rate tolerance and more misses before the fault; --allow-faults resets a fault
    # the check did not provoke (documented semantics)
    sim = _sim("simulator.max_missed_commands:=100")
    rc, out = _check("--duration", "1", "--allow-faults", "--rate-tolerance", "0.25", sim=sim)
    assert rc == 0, out
    assert _lines(out) == dict.fromkeys(CHECKS, "PASS"), out
    assert re.search(r"held U on \d+ samples \(max_missed_commands 100, from diagnostics", out)
    assert "brakes on" in out and "commands_rejected +8" in out


def test_lockstep_simulator_passes_every_check_strictly(ros_domain_id):
    sim = _sim("simulator.mode:=lockstep", "simulator.lockstep_timeout:=0.01")
    rc, out = _check("--duration", "1", sim=sim)
    assert rc == 0, out
    assert _lines(out) == dict.fromkeys(CHECKS, "PASS"), out
    assert "sim time" in out and "1000.0 Hz by stamps (steps per sim second)" in out
    assert "held U on 20 samples" in out or "held U on 21 samples" in out


def test_a_500hz_driver_with_a_diagnostic_updater_status_name_passes_every_check(ros_domain_id):
    # a UR-class arm: samples every 2 ms (deadlines and max_missed_commands in samples),
    # published 1.5–1.9 ms late (in sim time: before the next tick, no loop delay), its status
    # named "<node>: arm" (CONTRACT.md: both names are valid)
    sim = _sim("simulator.mode:=lockstep", "simulator.lockstep_timeout:=0.01",
               "simulator.publish_every:=2", "simulator.transport_delay:=0.0015",
               "simulator.jitter:=0.0002", "simulator.diagnostic_name:='simulator: arm'")
    rc, out = _check("--duration", "1", "--rate", "500", sim=sim)
    assert rc == 0, out
    assert _lines(out) == dict.fromkeys(CHECKS, "PASS"), out
    assert "500.0 Hz by stamps (steps per sim second)" in out and "largest gap 2.00 ms" in out
    assert "held U on 20 samples" in out or "held U on 21 samples" in out


def test_a_wrong_stiffness_in_the_configuration_fails_units(ros_domain_id, tmp_path):
    config = tmp_path / "soft.yaml"
    text = PAPER.read_text()
    config.write_text(text.replace("stiffness: [2000.0, 2000.0]", "stiffness: [1000.0, 1000.0]"))
    sim = _sim("simulator.mode:=lockstep", "simulator.lockstep_timeout:=0.01")
    rc, out = _check("--duration", "0.5", "--config", str(config), sim=sim)
    assert rc == 1, out
    lines = _lines(out)
    assert lines.pop("units") == "FAIL" and "effort != K(θ − q)" in out, out
    assert set(lines.values()) == {"PASS"}, out


def test_no_arm_fails_with_status_1(ros_domain_id):
    rc, out = _check("--timeout", "1", "--namespace", "/nobody")
    assert rc == 1, out
    assert "FAIL sequence: no arm in namespace '/nobody' within 1 s" in out, out
    assert set(_lines(out).values()) == {"FAIL"}, out


def test_bad_arguments_exit_2(ros_domain_id, tmp_path):
    rc, out = _check("--duration", "0")
    assert rc == 2 and "--duration" in out, out
    rc, out = _check("--config", str(tmp_path / "absent.yaml"))
    assert rc == 2 and "absent.yaml" in out and "Traceback" not in out, out


def _faulted(rec: Recording, n_held: int, *, brakes: bool = True) -> cd.FaultRun:
    """Commands stop after sample 499: U held on ``n_held`` samples, then brakes (or not)."""
    U = np.array([2.5, 2.0])
    rec.phases = [ProbeSpan("fault", T0 + 500 * H_NS, T0 + 1200 * H_NS),
                  ProbeSpan("reset", T0 + 1200 * H_NS, T0 + 10**12)]  # fmt: skip
    for i in range(400, 500):  # running on time before the stop
        rec.sent[rec.motor[i - 1].stamp_ns] = U
        replace(rec.motor, i, effort=tuple(U))
    for i in range(500, 1200):
        applied = i < 500 + n_held or not brakes
        replace(rec.motor, i, effort=tuple(U) if applied else (0.0, 0.0))
    rec.diag = [DiagMsg(T0 + 499 * H_NS, _status("running")),
                DiagMsg(T0 + (500 + n_held) * H_NS, _status("fault", consecutive_missed="20")),
                DiagMsg(T0 + 1201 * H_NS, _status("waiting"))]  # fmt: skip
    return cd.FaultRun(T0 + 499 * H_NS, U, 20, "test", True, True, "fault cleared")


@pytest.mark.parametrize(
    ("n_held", "brakes", "fragment"),
    [(20, True, ""), (21, True, ""), (25, True, "25 samples with the held command"),
     (19, True, "19 samples with the held command before the brakes, expected 20..21"),
     (20, False, "no brakes")],
)  # fmt: skip
def test_fault_after_max_missed_commands_then_brakes(n_held, brakes, fragment):
    rec = synthetic()
    result = cd.check_fault(rec, JOINTS, np.array([200.0, 200.0]), _faulted(rec, n_held,
                                                                           brakes=brakes))
    if fragment:
        assert_fails(result, fragment)
    else:
        assert result.passed and f"held U on {n_held} samples" in result.detail, result.line()


def test_fault_left_without_reset_fails():
    rec = synthetic()
    run = _faulted(rec, 20)
    rec.diag.insert(2, DiagMsg(T0 + 1100 * H_NS, _status("running")))  # the ignored command
    assert_fails(cd.check_fault(rec, JOINTS, np.array([200.0, 200.0]), run),
                 "state ['running'] before reset_fault")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_while_waiting_for_the_arm_exits_128_plus_its_number(ros_domain_id, sig):
    """No arm in this domain: the check waits for it; SIGINT / SIGTERM end it, 130 / 143 (the
    exit status of bring-up and the nodes, README), with its one line and no traceback."""
    proc = subprocess.Popen([sys.executable, "-m", "flexjoint_tools.cli", "check-driver"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=dict(os.environ))  # fmt: skip
    try:
        first = proc.stdout.readline()  # printed once the probe node exists
        assert first.startswith("check-driver: arm in namespace"), first
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=LIVENESS)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 128 + sig, first + out
    assert "interrupted" in out and "Traceback" not in out, out
