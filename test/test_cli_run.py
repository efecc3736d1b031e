"""`flexjoint run | simulate | report` end to end: bags, determinism, replay, errors.

The bag is checked with rosbags (an independent reader) and with the project's reader.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from flexjoint_bag import BagReader
from flexjoint_tools.cli import main

DURATION = 3.0  # covers free motion, the approach, the first impact and the floor contact


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    root = tmp_path_factory.mktemp("runs")
    a, b = root / "a", root / "b"
    for bag in (a, b):
        assert main(["run", "--duration", str(DURATION), "--bag", str(bag), "--quiet"]) == 0
    return a, b


def test_run_bag_is_a_rosbag2_mcap_readable_by_rosbags(bags):
    bag = bags[0]
    meta = (bag / "metadata.yaml").read_text()
    assert "version: 9" in meta and "storage_identifier: mcap" in meta
    assert (bag / f"{bag.name}_0.mcap").is_file()
    samples = round(DURATION / 1e-3) + 1
    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as r:
        counts = {c.topic: c.msgcount for c in r.connections}
        for topic in ("/joint_states", "/motor_states", "/constraint_states", "/contact_wrench",
                      "/clock", "/motor_command", "/lyapunov", "/ee_reference", "/ee_nominal"):
            assert counts[topic] == samples, topic
        assert counts["/task_phase"] >= 4  # initial free, approach, impact, constrained
        assert counts["/diagnostics"] == int(DURATION) + 1  # 1 Hz
        js = [c for c in r.connections if c.topic == "/joint_states"]
        for _, t, raw in r.messages(connections=js):
            msg = store.deserialize_cdr(raw, "sensor_msgs/msg/JointState")
            assert list(msg.name) == ["joint1", "joint2"]
            assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == t  # sim time
            break
        phases = [c for c in r.connections if c.topic == "/task_phase"]
        seen = [json.loads(store.deserialize_cdr(raw, "std_msgs/msg/String").data)["phase"]
                for _, _, raw in r.messages(connections=phases)]
        assert seen[:4] == ["free", "approach", "impact", "constrained"]


def test_headless_run_is_deterministic(bags):
    a, b = (BagReader(x) for x in bags)
    for topic in ("joint_states", "motor_states", "constraint_states", "motor_command"):
        xa, xb = a.arrays(topic), b.arrays(topic)
        for field in ("position", "velocity", "effort"):
            assert np.array_equal(xa[field], xb[field]), (topic, field)
    assert np.array_equal(a.arrays("lyapunov")["data"], b.arrays("lyapunov")["data"])


def test_simulate_replays_torques_to_round_off(bags, tmp_path):
    out = tmp_path / "replay"
    assert main(["simulate", "--torques", str(bags[0]), "--bag", str(out)]) == 0
    ref, rep = BagReader(bags[0]), BagReader(out)
    for topic in ("joint_states", "motor_states", "constraint_states"):
        x, y = ref.arrays(topic), rep.arrays(topic)
        assert np.array_equal(x["stamp_ns"], y["stamp_ns"])
        for field in ("position", "velocity", "effort"):
            # same plant, same inputs: bit-identical, far inside "round-off"
            assert np.array_equal(x[field], y[field]), (topic, field)


def test_report_from_bag(bags, tmp_path):
    out = tmp_path / "report"
    assert main(["report", str(bags[0]), "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["rounds"][0]["finite"]
    assert summary["cycles"][0]["t_0"] is not None
    assert {"free", "approach", "impact", "constrained"} <= set(summary["phases_visited"])
    for name in ("fig1_left_tip_path", "fig1_right_V_first_round", "fig2_V_tau0",
                 "fig3_U1_first_round", "fig5_7_tip_xy"):
        png = out / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("arm.stiffness=[-2000, 2000]", "arm.stiffness[0]"),
        ("task.circle.radius=2.0", "task.circle"),
        ("control.nu_p=[10.0]", "control.nu_p"),
        ("control.gama_1=3", "control.gama_1"),
        ("arm.initial.q=[1.5, 0.0]", "arm.initial.q"),
    ],
)
def test_invalid_configuration_exits_2_naming_the_key(override, key, tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "flexjoint_tools.cli", "run", "--duration", "0.1", "--bag",
         str(tmp_path / "x"), "--set", override, "--quiet"],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    assert key in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "x").exists() or not any(Path(tmp_path / "x").iterdir())
