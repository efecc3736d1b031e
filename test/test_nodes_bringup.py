"""``flexjoint bringup`` over real DDS: supervisor (recorder + phase logic), simulator and
controller as separate processes, in realtime and lockstep.

What is asserted: the nodes come from the launch files (launch/*.launch.xml); the bag is
finalized and readable by ``rosbags`` and by BagReader; per topic
it holds exactly the messages published (checked against the publishers' own counters in their
diagnostics, between any two of their snapshots, and against the supervisor's counts of its own
messages); the phases advance (free -> approach -> impact, first impact at ~2.44 s of task
time); lockstep runs are deterministic and equal the headless loop; the markers node's
``robot_description`` is the URDF of the configuration and every recorded ``arm_markers`` array
draws the arm at the forward kinematics of the recorded joint angles of its stamp (links, tip),
the recorded p_d, p_nc and contact force of theirs, and the configured planes. Each test has its
own ROS domain (conftest ``ros_domain_id``) on localhost; timing only in liveness timeouts.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from flexjoint_bag import BagReader
from flexjoint_common.arm_markers import FORCE_SCALE, VIEW_TOPIC_TYPES
from flexjoint_common.constraints import HalfPlaneSet
from flexjoint_common.model import build_model
from flexjoint_common.overrides import apply_overrides
from flexjoint_common.urdf import arm_urdf
from flexjoint_control.config import load_control_config
from flexjoint_control.headless.recording import TOPIC_TYPES
from flexjoint_control.headless.runner import build_loop, load_run_config, simulate
from flexjoint_tools.bringup import BringupResult, bringup
from flexjoint_tools.snapshot import render_snapshot

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "config" / "paper.yaml"
H_NS = 1_000_000
FIRST_IMPACT = 2.444  # s of task time: the headless run of config/paper.yaml
FAST_DIAG = "simulator.diagnostics_period=0.1"


def _config(tmp_path: Path, *sets: str) -> Path:
    """config/paper.yaml with diagnostics every 0.1 s (more snapshots to check counts)."""
    return apply_overrides(PAPER, [FAST_DIAG, *sets])


def _run(tmp_path: Path, name: str, mode: str, duration: float, *sets: str, **kw: Any):
    res = bringup(_config(tmp_path, *sets), duration=duration, bag=tmp_path / name, mode=mode,
                  timeout=120.0, **kw)  # fmt: skip
    assert res.status == 0, (res.message, res.summary, _logs(res))
    return res


def _logs(res: BringupResult) -> str:
    log_dir = res.bag.with_name(res.bag.name + ".log")
    return "\n".join(f"--- {p.name}\n{p.read_text()[-3000:]}" for p in sorted(log_dir.glob("*")))


def _statuses(reader: BagReader, name: str) -> list[tuple[int, dict[str, str]]]:
    """(header stamp, values) of every status ``name`` in the bag's diagnostics, in order."""
    out = []
    for m in reader.messages(["diagnostics"]):
        for st in m.msg.status:
            if st.name == name:
                out.append((m.publish_time_ns, {kv.key: kv.value for kv in st.values}))
    return out


def check_bag(res: BringupResult, mode: str) -> dict[str, Any]:
    """The bag's completeness and readability; returns its arrays and phases."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    bag = res.bag
    summary = res.summary
    assert summary["complete"], summary
    assert sum(summary["lost"].values()) == 0, summary["lost"]  # the middleware lost nothing
    reader = BagReader(bag)
    assert reader.complete, reader.problem
    counts = {t.lstrip("/"): info.count for t, info in reader.topics.items()}
    assert set(counts) == {t.lstrip("/") for t in {**TOPIC_TYPES, **VIEW_TOPIC_TYPES}}
    assert counts == summary["recorded"]

    # rosbags reads it: every topic, every message deserializes with the Jazzy typestore
    typestore = get_typestore(Stores.ROS2_JAZZY)
    seen: dict[str, int] = {}
    with Reader(bag) as rb:
        for conn, _, raw in rb.messages():
            typestore.deserialize_cdr(raw, conn.msgtype)
            seen[conn.topic.lstrip("/")] = seen.get(conn.topic.lstrip("/"), 0) + 1
        assert {c.topic: c.msgcount for c in rb.connections} == {
            "/" + t: n for t, n in counts.items()
        }
    assert seen == {t: n for t, n in counts.items() if n}

    # nothing dropped: between two snapshots of a publisher's counter, the bag holds exactly
    # the messages it published (by header stamp)
    js = reader.arrays("joint_states")
    stamps = js["stamp_ns"]
    arm = [(s, v) for s, v in _statuses(reader, "arm") if v["state"] == "running"]
    assert len(arm) >= 2, "too few arm diagnostics to check the counts"
    arm_topics = ["joint_states", "motor_states", "constraint_states", "contact_wrench"]
    if mode == "lockstep":
        arm_topics.append("/clock")
    topic_stamps = {t: reader.arrays(t)["stamp_ns"] for t in arm_topics}
    checked = 0
    for (t0, v0), (t1, v1) in itertools.pairwise(arm):
        published = int(v1["samples_published"]) - int(v0["samples_published"])
        for topic, st in topic_stamps.items():
            n = int(np.count_nonzero((st > t0) & (st <= t1)))
            assert n == published, (topic, t0, t1, n, published)
        checked += published
    # not vacuous: one diagnostics period (1 s, config/paper.yaml) of samples at least, at half
    # the 1 kHz rate or more (a loaded realtime arm skips periods; how many periods a 3 s run
    # spans depends on its start-up: 1 to 3)
    assert 0.5 * 1000 <= checked <= len(stamps), (checked, len(stamps))
    mc = reader.arrays("motor_command")
    ctl = _statuses(reader, "controller")
    ctl = [(v, int(v["last_command_stamp_ns"])) for _, v in ctl if v["state"] == "running"]
    # the controller reports at 1 Hz of wall time: a fast lockstep run may leave a single
    # running report, and then the per-interval count is checked by the arm's counters only
    assert len(ctl) >= (2 if mode == "realtime" else 1)
    for (v0, l0), (v1, l1) in itertools.pairwise(ctl):
        if v0["commands_resent"] != v1["commands_resent"]:
            continue
        n = int(np.count_nonzero((mc["stamp_ns"] > l0) & (mc["stamp_ns"] <= l1)))
        assert n == int(v1["commands_published"]) - int(v0["commands_published"]), (l0, l1)
    assert counts["lyapunov"] == counts["motor_command"]  # published in pairs
    for own in ("ee_reference", "ee_nominal", "task_phase"):
        assert summary["published"][own] == counts[own], own
    # every command carries the stamp of a sample, stamped >= the origin
    origin = summary["origin_ns"]
    assert np.all(np.isin(mc["stamp_ns"], stamps)) and mc["stamp_ns"].min() >= origin
    ref = reader.arrays("ee_reference")["stamp_ns"]  # one per sample (re-publications aside)
    distinct = np.unique(stamps)
    assert np.array_equal(ref, distinct[distinct >= origin][: len(ref)])

    phases = [json.loads(m.msg.data) for m in reader.messages(["task_phase"])]
    assert phases[0]["phase"] == "free" and phases[0]["origin_ns"] == origin
    assert [p["phase"] for p in phases[:3]] == ["free", "approach", "impact"], phases
    assert abs(phases[2]["task_time"] - FIRST_IMPACT) < 0.02, phases
    check_markers(bag)
    return {"reader": reader, "js": js, "mc": mc, "phases": phases, "counts": counts}


def _by_stamp(arrays: dict[str, np.ndarray], field: str) -> dict[int, np.ndarray]:
    return {int(s): v for s, v in zip(arrays["stamp_ns"], arrays[field], strict=True)}


def check_markers(bag: Path, config: Path = PAPER) -> int:
    """robot_description and every arm_markers array of the bag against the configuration and
    the recorded states (decoded by rosbags); returns the number of arrays."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    cfg = load_control_config(config)
    arm, planes = cfg.arm, HalfPlaneSet.from_params(cfg.constraints)
    model = build_model(arm)
    reader = BagReader(bag)
    q_of = _by_stamp(reader.arrays("joint_states"), "position")
    p_d_of = _by_stamp(reader.arrays("ee_reference"), "point")
    p_nc_of = _by_stamp(reader.arrays("ee_nominal"), "point")
    wrench = reader.arrays("contact_wrench")
    force_of = _by_stamp(wrench, "force")
    typestore = get_typestore(Stores.ROS2_JAZZY)
    arrays, urdf = [], []
    with Reader(bag) as rb:
        for conn, _, raw in rb.messages():
            if conn.topic == "/arm_markers":
                arrays.append(typestore.deserialize_cdr(raw, conn.msgtype).markers)
            elif conn.topic == "/robot_description":
                urdf.append(typestore.deserialize_cdr(raw, conn.msgtype).data)
    assert urdf == [arm_urdf(arm)]
    assert arrays, "no arm_markers recorded"

    def stamp(m: Any) -> int:
        return m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec

    def xyz(p: Any) -> np.ndarray:
        return np.array([p.x, p.y, p.z])

    first, last = min(q_of), max(q_of)
    checked = 0
    complete = dict.fromkeys(("desired_tip", "nominal_tip", "contact_force"), 0)
    for markers in arrays:
        by = {(m.ns, m.id): m for m in markers}
        assert {m.header.frame_id for m in markers} == {"world"}
        # the recorder ends with the run: nothing drawn from a later sample
        assert max(stamp(m) for m in markers) <= last
        if stamp(by["links", 0]) < first:  # the markers node met the arm before the recorder
            continue
        checked += 1
        links = by["links", 0]
        q = q_of[stamp(links)]
        tip = np.array([*model.tip(q), 0.0])
        elbow = np.array([arm.link_lengths[0] * np.cos(q[0]),
                          arm.link_lengths[0] * np.sin(q[0]), 0.0])  # fmt: skip
        pts = np.array([xyz(p) for p in links.points])
        np.testing.assert_allclose(pts, [[0, 0, 0], elbow, tip], atol=1e-12)
        np.testing.assert_allclose(xyz(by["tip", 0].pose.position), tip, atol=1e-12)
        for ns, values in (("desired_tip", p_d_of), ("nominal_tip", p_nc_of)):
            m = by.get((ns, 0))  # none before the markers node got its first ee_reference
            assert m is not None or not complete[ns], f"{ns} went missing"  # then always
            if m is not None:
                assert np.array_equal(xyz(m.pose.position), values[stamp(m)]), ns
                complete[ns] += 1
        arrow = by.get(("contact_force", 0))
        if arrow is not None:
            start, end = (xyz(p) for p in arrow.points)
            np.testing.assert_allclose(start, tip, atol=1e-12)
            f = force_of[stamp(arrow)]
            np.testing.assert_allclose(end - start, FORCE_SCALE * np.array([f[0], f[1], 0.0]),
                                       atol=1e-12)  # fmt: skip
            complete["contact_force"] += 1
        for i in range(planes.m):
            plane = by["constraints", i]
            c = xyz(plane.pose.position)
            assert abs(planes.normals[i] @ c[:2] + planes.offsets[i]) < 1e-12  # on the line
            o = plane.pose.orientation  # the box's x axis (thin side) is the normal
            x_axis = [1 - 2 * (o.y**2 + o.z**2), 2 * (o.x * o.y + o.w * o.z)]
            np.testing.assert_allclose(x_axis, planes.normals[i], atol=1e-12)
    # from the task's origin on (the supervisor's ee_reference), every array has them all
    assert min(complete.values()) > 0, (complete, checked)
    return checked


def _values(reader: BagReader) -> dict[str, np.ndarray]:
    """The run's values, one row per sample (a held sample re-published while the arm
    waited for its controller is the same message again: kept once)."""
    out = {}
    for topic in ("joint_states", "motor_states", "constraint_states", "motor_command"):
        a = reader.arrays(topic)
        _, first = np.unique(a["stamp_ns"], return_index=True)
        for field in ("position", "velocity", "effort"):
            out[f"{topic}.{field}"] = a[field][first]
        out[f"{topic}.stamp"] = a["stamp_ns"][first]
    # V goes out with each command, a resent one too (below): one per command stamp
    ly, mc = reader.arrays("lyapunov")["data"], reader.arrays("motor_command")["stamp_ns"]
    _, first = np.unique(mc[: len(ly)], return_index=True)
    out["lyapunov"] = ly[first]
    out["ee_reference"] = reader.arrays("ee_reference")["point"]
    out["ee_nominal"] = reader.arrays("ee_nominal")["point"]
    return out


def test_lockstep_bringup_is_deterministic_and_equals_the_headless_loop(tmp_path, ros_domain_id):
    duration = 3.0
    runs = [_run(tmp_path, f"lock{i}", "lockstep", duration) for i in range(2)]
    checked = [check_bag(r, "lockstep") for r in runs]
    n = round(duration * 1e9 / H_NS) + 1
    for r, c in zip(runs, checked, strict=True):  # from sample 0 (the arm waits for its controller)
        st = c["js"]["stamp_ns"]
        assert np.array_equal(np.unique(st), np.arange(n) * H_NS)
        assert set(st[: len(st) - n + 1].tolist()) == {0}  # re-publications of sample 0 only
        # one command per sample; a sample re-published after its answer went out (the arm
        # waiting for its first command) gets the same answer again (controller: resent)
        mst = c["mc"]["stamp_ns"]
        assert np.array_equal(np.unique(mst), np.arange(n) * H_NS)
        resent = np.flatnonzero(np.diff(mst) == 0) + 1
        assert all(np.array_equal(c["mc"]["effort"][i], c["mc"]["effort"][i - 1]) for i in resent)
        assert len(mst) - n == len(resent) == int(r.controller_final.get("commands_resent", 0))
    # flexjoint snapshot draws an instant of the recorded markers (the links' blue is there)
    import matplotlib.image

    png, stamp = render_snapshot(runs[0].bag, tmp_path / "snapshot.png", at=2.5)
    assert stamp in set(checked[0]["js"]["stamp_ns"].tolist())
    assert abs(stamp - runs[0].summary["origin_ns"] - 2.5e9) < 0.1e9
    pixels = matplotlib.image.imread(png)[..., :3]
    assert np.any(np.all(np.abs(pixels - [0.2, 0.4, 0.8]) < 0.02, axis=-1))
    a, b = (_values(c["reader"]) for c in checked)
    for key in a:  # two runs: identical values
        assert np.array_equal(a[key], b[key]), key
    assert [p["phase"] for p in checked[0]["phases"]] == [p["phase"] for p in checked[1]["phases"]]

    # the headless loop (headless.runner) with the nodes' time base, t = stamp - t0:
    # bit-identical samples, commands and V
    cfg = load_run_config(PAPER)
    loop = build_loop(cfg)
    js = {k.partition(".")[2]: v for k, v in a.items() if k.startswith("joint_states.")}
    q, dq, U, V = np.zeros((n, 2)), np.zeros((n, 2)), np.zeros((n, 2)), np.zeros(n)
    for k in range(n):
        s = dataclasses.replace(loop.sample, t=int(js["stamp"][k]) / 1e9)
        _, cmd = loop.command(s)
        q[k], dq[k], U[k], V[k] = s.q, s.dq, cmd.U, cmd.V
        if k < n - 1:
            loop.advance(cmd.U)
    assert np.array_equal(q, js["position"]) and np.array_equal(dq, js["velocity"])
    assert np.array_equal(U, a["motor_command.effort"]) and np.array_equal(V, a["lyapunov"])

    # runner.simulate itself: the plant stamps samples on the integer-nanosecond grid
    # (Plant.next_time, t = k h_ns / 1e9, as the simulator node does), so the headless run and
    # the lockstep run over DDS are bit-identical, samples and commands
    res = simulate(cfg, duration)
    assert len(res.t) == n
    assert np.array_equal(res.q, js["position"]) and np.array_equal(res.dq, js["velocity"])
    assert np.array_equal(res.U_cmd, a["motor_command.effort"])
    headless = [(tr.phase.value, round(tr.stamp * 1e3)) for tr in res.transitions]
    live = [(p["phase"], round(p["task_time"] * 1e3)) for p in checked[0]["phases"][1:]]
    assert live == headless


def test_realtime_bringup_records_every_message_and_advances_phases(tmp_path, ros_domain_id):
    # the graph is under test, not the machine's timing (bench/realtime_loop.py measures it):
    # deadline misses do not latch the fault here
    res = _run(tmp_path, "rt", "realtime", 3.0, "simulator.max_missed_commands=1000000000")
    c = check_bag(res, "realtime")
    st = c["js"]["stamp_ns"]
    assert np.all(np.diff(st) > 0)
    origin = res.summary["origin_ns"]
    assert (st[-1] - origin) >= 3.0e9 and (st[-1] - origin) < 3.0e9 + 50 * H_NS
    assert res.summary["log_clock"] == "system"
    arm = res.summary["last_diagnostics"]["arm"]
    assert arm["state"] == "running", arm
    # same samples, same decisions: the replica agrees with the supervisor when the controller
    # answered every sample of the task; a loaded machine makes it skip some (keep-last 1: it
    # answers the newest), and a phase change detected on a skipped sample is then seen one
    # sample later, which the controller counts and logs (its docstring)
    answered = set(c["mc"]["stamp_ns"].tolist())
    last = max(answered)  # the recording may end between a sample and its answer
    task = {s for s in np.unique(st).tolist() if origin <= s <= last}
    skipped = len(task - answered)
    disagreements = res.controller_final["phase_disagreements"]
    if skipped == 0:
        assert disagreements == 0
    else:
        assert disagreements <= 2 * len(c["phases"]), (skipped, disagreements)


def test_bringup_with_an_external_arm(tmp_path, ros_domain_id):
    """--arm external: the arm runs before and after; supervisor and controller join it."""
    cfg = _config(tmp_path)
    sim = subprocess.Popen(
        [sys.executable, "-m", "flexjoint_sim.nodes.simulator", "--ros-args", "--params-file",
         str(cfg), "-p", "simulator.mode:=lockstep", "-p", "simulator.lockstep_timeout:=0.2"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        res = bringup(cfg, duration=1.0, bag=tmp_path / "ext", mode="lockstep", arm="external",
                      timeout=120.0)  # fmt: skip
        assert res.status == 0, (res.message, _logs(res))
        assert set(res.nodes) == {"supervisor", "controller", "markers"}
        assert sim.poll() is None  # the external arm is not stopped
    finally:
        sim.send_signal(signal.SIGINT)
        out, _ = sim.communicate(timeout=30)
    assert sim.returncode == 0 and "Traceback" not in out, out
    reader = BagReader(res.bag)
    js = reader.arrays("joint_states")["stamp_ns"]
    mc = reader.arrays("motor_command")["stamp_ns"]
    # the arm held sample 0 (re-published while waiting) until commanded, then one command each
    assert np.array_equal(np.unique(js), np.arange(1001) * H_NS)
    assert set(js[: len(js) - 1000].tolist()) == {0}
    assert np.array_equal(mc, np.arange(1001) * H_NS)
    assert sum(res.summary["lost"].values()) == 0


def test_bringup_invalid_configuration_exits_2(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(PAPER.read_text().replace("gamma_2: 1.0", "gamma_2: -1.0"))
    proc = subprocess.run(
        [sys.executable, "-m", "flexjoint_tools.cli", "bringup", "--config", str(bad),
         "--duration", "1", "--bag", str(tmp_path / "b")],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "control.gamma_2" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "b").exists()


def test_supervisor_finalizes_the_bag_on_sigterm(tmp_path, ros_domain_id):
    """No arm, no duration: SIGTERM ends the recording with a complete bag and its summary."""
    ready = tmp_path / "ready.json"
    proc = subprocess.Popen(
        [sys.executable, "-m", "flexjoint_control.nodes.supervisor", "--ros-args",
         "--params-file", str(PAPER), "-p", f"bag:={tmp_path / 'bag'}",
         "-p", f"ready_file:={ready}"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        for _ in range(600):
            if ready.exists() or proc.poll() is not None:
                break
            time.sleep(0.05)
        assert json.loads(ready.read_text())["bag"] == str(tmp_path / "bag")
    finally:
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0 and "Traceback" not in out, out
    reader = BagReader(tmp_path / "bag")
    assert reader.complete and set(reader.topics) == {
        "/" + t.lstrip("/") for t in {**TOPIC_TYPES, **VIEW_TOPIC_TYPES}
    }
    summary = json.loads((tmp_path / "bag" / "supervisor.json").read_text())
    assert summary["origin_ns"] is None and summary["recorded"]["joint_states"] == 0


def test_bringup_log_path_taken_by_a_file_is_a_clear_error(tmp_path):
    """The nodes log to BAG.log/: a file there is a configuration error (exit 2), not a
    traceback, and nothing is started."""
    (tmp_path / "b.log").write_text("not a directory")
    proc = subprocess.run(
        [sys.executable, "-m", "flexjoint_tools.cli", "bringup", "--duration", "1", "--bag",
         str(tmp_path / "b")],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "log directory" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "b").exists()
