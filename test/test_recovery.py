"""Recovery from an arm fault, end to end over DDS (issue 11): real nodes, realtime, recorded.

``flexjoint bringup --auto-reset 2`` (the :func:`~flexjoint_tools.bringup.bringup` API), in
lockstep with ``lockstep_timeout`` 0.25 s and ``max_missed_commands`` 4: the controller is
stopped (SIGSTOP, 1.5 s: more than 4 timeouts) in the first constrained phase, so the arm
latches its fault and brakes. Then:

- the controller holds off: (next to) no command is stamped between the fault and the next task;
- the supervisor ends task 1 (a ``task_phase`` ``"event": "end"`` naming the fault), counts a
  fault, not an arm restart, resets the arm itself (auto_reset) and starts task 2 from where the
  arm stopped (a new origin, the free phase as at start-up);
- task 2's second round has free-phase tip error ≤ 1e-4 m, the acceptance figure of the paper
  run (test_paper_acceptance.py: from round 2 on);
- the bag tells the story: the arm's diagnostics running → fault → waiting → running, both tasks.

Lockstep with long timeouts, at normal scheduling, so that only the provoked stall faults the
arm on a loaded machine (realtime runs here saw 50 ms stalls of the arm's own loop, which fault
it; lockstep at SCHED_FIFO starved the recorder, which then lost samples; at a load average of
30, a controller answered 20 samples in a row more than 50 ms late); 15.6 s of task time, about
20 s of wall time on an idle machine. Timing is printed, never asserted.
"""

from __future__ import annotations

import json
import os
import re
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from bag_status import arm_statuses

from flexjoint_bag import BagReader
from flexjoint_common.model import build_model
from flexjoint_control.config import load_control_config
from flexjoint_tools.bringup import bringup

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "config" / "paper.yaml"
NS = 1_000_000_000
DURATION = 12.4  # task 2 runs through its round-2 free phase (τ₀ of round 2 ≈ 12.2 s)


class _Lines:
    """A text sink for bringup's progress lines, read by the test thread."""

    def __init__(self) -> None:
        self.text = ""

    def write(self, s: str) -> int:
        self.text += s
        return len(s)

    def flush(self) -> None:
        pass


def _wait(pred, what: str, runner: threading.Thread, timeout: float = 180.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = pred()
        if value:
            return value
        if not runner.is_alive():
            pytest.fail(f"bring-up ended waiting for {what}")
        time.sleep(0.005)
    pytest.fail(f"timed out waiting for {what}")


def test_fault_in_constrained_phase_auto_reset_new_task_tracks_again(tmp_path, ros_domain_id):
    bag = tmp_path / "recovery"
    log = tmp_path / "recovery.log" / "supervisor.log"
    out = _Lines()
    result = {}
    extra = {
        "supervisor": ["auto_reset_delay:=0.2", "diagnostics_period:=0.1"],
        "simulator": ["simulator.diagnostics_period:=0.2", "simulator.lockstep_timeout:=0.25",
                      "simulator.max_missed_commands:=4"],
    }

    def run() -> None:
        result["res"] = bringup(PAPER, duration=DURATION, bag=bag, mode="lockstep",
                                auto_reset=2, timeout=300.0, priority=0, extra_params=extra,
                                out=out)

    runner = threading.Thread(target=run, daemon=True)
    runner.start()
    pid = int(_wait(lambda: re.search(r"controller started \(pid (\d+)", out.text),
                    "the controller", runner).group(1))  # fmt: skip
    _wait(lambda: log.exists() and ": constrained (cycle 1" in log.read_text(), "task 1's "
          "first constrained phase", runner)  # fmt: skip
    os.kill(pid, signal.SIGSTOP)
    time.sleep(1.5)
    os.kill(pid, signal.SIGCONT)
    runner.join(timeout=330.0)
    assert not runner.is_alive()
    res = result["res"]
    sup_log = log.read_text()
    assert res.summary.get("complete"), (res.message, out.text[-2000:])
    counters = res.summary["counters"]
    assert counters["arm_faults"] == 1 and counters["auto_resets"] == 1, counters
    assert counters["arm_restarts"] == 0 and counters["tasks"] == 2, counters
    assert "Traceback" not in sup_log

    reader = BagReader(bag)
    assert reader.complete, reader.problem
    phases = [json.loads(m.msg.data) for m in reader.messages(["task_phase"])]
    end = [d for d in phases if d.get("event") == "end"]
    assert len(end) == 1 and end[0]["task"] == 1 and "arm fault" in end[0]["reason"], end
    assert end[0]["phase"] == "constrained"
    task2 = [d for d in phases if d["task"] == 2]
    origin2 = task2[0]["origin_ns"]
    assert task2[0]["phase"] == "free" and task2[0]["stamp_ns"] == origin2
    # the arm's story: running -> fault (missed commands) -> waiting (reset) -> running
    arm = [(t, v["state"], v["fault_reason"]) for t, v in arm_statuses(reader)]
    states = [s for _, s, _ in arm]
    i = states.index("fault")
    assert "running" in states[:i] and "missed" in arm[i][2], arm[i]
    j = states.index("waiting", i)
    assert "running" in states[j:]
    fault_ns = arm[i][0]
    # the controller held off: no command into the faulted arm, beyond the few samples it may
    # answer between SIGCONT and the fault's diagnostics (thousands before the fix)
    cmd = reader.arrays("motor_command")["stamp_ns"]
    into_fault = int(((cmd > fault_ns) & (cmd < origin2)).sum())
    assert into_fault <= 10, into_fault
    assert int((cmd >= origin2).sum()) > 10_000  # task 2 was commanded

    # task 2, round 2 (index 1): its free phase tracks the nominal again
    free = next(k for k, d in enumerate(task2) if d["phase"] == "free" and d["round"] == 1)
    a, b = task2[free]["stamp_ns"], task2[free + 1]["stamp_ns"]
    js = reader.arrays("joint_states")
    ref = reader.arrays("ee_reference")
    model = build_model(load_control_config(PAPER).arm)
    sel = (js["stamp_ns"] > a) & (js["stamp_ns"] < b)
    p_d = dict(zip(ref["stamp_ns"].tolist(), ref["point"][:, :2], strict=True))
    err = [np.linalg.norm(model.tip(q) - p_d[s])
           for s, q in zip(js["stamp_ns"][sel].tolist(), js["position"][sel], strict=True)
           if s in p_d]  # fmt: skip
    assert len(err) >= (b - a) / 1e6 - 1
    assert max(err) <= 1e-4, max(err)
    v_task2 = [f"{c['V_tau_0']:.3g}" for c in res.summary["cycles"] if c["task"] == 2]
    print(f"\nrecovery: fault {arm[i][2]!r}; task 2 origin {(origin2 - fault_ns) / NS:.2f} s after "
          f"the fault (auto_reset_delay 0.2 s); {into_fault} commands into the faulted arm; "
          f"task 2 round 2 free phase [{(a - origin2) / NS:.2f}, {(b - origin2) / NS:.2f}] s: "
          f"tip error max {max(err):.2e} m, RMS {np.sqrt(np.mean(np.square(err))):.2e} m; "
          f"V(tau_0) of task 2: {v_task2}; "
          f"wall {res.wall_time:.1f} s")
