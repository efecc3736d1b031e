"""Safe degradation under load (issue 11), end to end: SLOW (a 30 s realtime run, ~45 s wall).

Two busy processes at normal priority run beside a realtime bring-up with recording (the arm
and the controller at bring-up's SCHED_FIFO where the OS allows it). Whatever the machine does,
the run must either

- have no fault, and V (6) stay bounded: from the second round on, V ≤ 10 × the largest V(τ₀)
  of the first round (the headless paper run: max V 0.059 against 10 × 0.042), V finite; or
- end in a clean fault: the arm never applies a command older than ``max_missed_commands``
  periods (every sample with a non-zero applied torque is within that many periods, plus one
  step and 2 ms of stamp jitter, of the newest command stamped before it), the fault reason is
  missed deadlines, and V stayed bounded (as above) until then.

Never a divergence: V above ``V(0) + control.V_rise_limit`` would make the controller stop
commanding (its reaction, V_rise_action: stop), which this test then reports as a failure.
The figures (faults, max V / first-round V(τ₀), commands missed) are printed.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from bag_status import arm_statuses

from flexjoint_bag import BagReader
from flexjoint_tools.bringup import bringup

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "config" / "paper.yaml"
NS = 1_000_000_000
H_NS = 1_000_000
DURATION = 30.0
MAX_MISSED = 20  # config/paper.yaml simulator.max_missed_commands
PERIOD_NS = 10 * NS  # the circle's period


@pytest.mark.slow
def test_two_busy_processes_beside_a_realtime_run_no_divergence(tmp_path, ros_domain_id):
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        res = bringup(PAPER, duration=DURATION, bag=tmp_path / "load", mode="realtime",
                      timeout=DURATION + 25.0)  # fmt: skip
    finally:
        for p in busy:
            p.kill()
            p.wait()
    reader = BagReader(tmp_path / "load")
    assert reader.complete, reader.problem
    assert res.summary["task"] == 1, res.summary.get("transitions")
    origin = res.summary["transitions"][0]["origin_ns"]  # (None in the summary once it ended)

    arm = [(t, v["state"], v["fault_reason"], v) for t, v in arm_statuses(reader)]
    faults = [a for a in arm if a[1] == "fault"]
    fault_ns = faults[0][0] if faults else None

    ms = reader.arrays("motor_states")
    cmd = np.sort(reader.arrays("motor_command")["stamp_ns"])
    V = np.asarray(reader.arrays("lyapunov")["data"]).reshape(-1)
    V_stamp = reader.arrays("motor_command")["stamp_ns"][: len(V)]
    assert np.all(np.isfinite(V))
    cycles = res.summary["cycles"]
    first = [c["V_tau_0"] for c in cycles if c["task"] == 1 and c["tau_0"] < PERIOD_NS / NS]
    # a fault before the first landing (a stall of the loaded arm's own loop counts its skipped
    # periods) is the other allowed outcome: then no V(tau_0) bounds V, the fault must be clean
    assert first or faults, cycles
    bound = 10.0 * max(first) if first else float("inf")
    later = V[(V_stamp - origin >= PERIOD_NS) & (V_stamp <= (fault_ns or V_stamp.max()))]
    ratio = float(later.max() / max(first)) if later.size and first else float("nan")

    # never a command older than max_missed_commands periods applied
    applied = np.any(ms["effort"] != 0.0, axis=1)
    st = ms["stamp_ns"][applied & (ms["stamp_ns"] > origin)]
    i = np.searchsorted(cmd, st, side="left") - 1  # newest command stamped before the sample
    age = (st - cmd[np.maximum(i, 0)])[i >= 0]
    worst = int(age.max()) if age.size else 0
    ctl = res.controller_final
    print(f"\nload: faults {len(faults)}"
          + (f" ({faults[0][2]!r} at t = {(fault_ns - origin) / NS:.2f} s)" if faults else "")
          + f"; max V from round 2 / first-round V(tau_0) = {ratio:.3g} (bound 10); V(tau_0) "
          f"{' '.join(format(c['V_tau_0'], '.3g') for c in cycles)}; oldest applied command "
          f"{worst / 1e6:.1f} ms; arm {arm[-1][3].get('commands_missed')} missed, "
          f"{arm[-1][3].get('overruns')} overruns; controller V_rise_events "
          f"{ctl.get('V_rise_events')}, phase disagreements {ctl.get('phase_disagreements')}, "
          f"resyncs {ctl.get('phase_resyncs')}")  # fmt: skip
    assert ctl.get("V_rise_events", 0) == 0, "V diverged: the controller's V_rise_limit fired"
    assert worst <= (MAX_MISSED + 1) * H_NS + 2 * H_NS, worst
    if later.size:
        assert later.max() <= bound, (later.max(), bound)
    if faults:
        assert "missed command deadlines" in faults[0][2], faults[0]
    else:
        assert res.status == 0, res.message
        assert (ms["stamp_ns"][-1] - origin) >= DURATION * NS - 50 * H_NS
