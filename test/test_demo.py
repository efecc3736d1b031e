"""``flexjoint demo`` (what ``make demo`` runs): bring-up over DDS or headless, then the report.

The bring-up case starts the real nodes in lockstep in the test's own ROS domain (conftest
``ros_domain_id``); both cases run in a fresh directory, as a new user's ``make demo`` does.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LIVENESS = 300.0  # s: generous, never a timing assertion


def _demo(cwd: Path, *args: str) -> tuple[int, str]:
    proc = subprocess.run([sys.executable, "-m", "flexjoint_tools.cli", "demo", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=LIVENESS)  # fmt: skip
    return proc.returncode, proc.stdout + proc.stderr


@pytest.mark.parametrize("mode", ["bringup", "headless"])
def test_demo_runs_the_paper_task_and_writes_its_report(tmp_path, ros_domain_id, mode):
    args = ["--duration", "4"] + (["--headless"] if mode == "headless" else [])
    rc, out = _demo(tmp_path, *args)
    assert rc == 0, out
    assert "Traceback" not in out, out
    lines = dict(line.split(":", 1) for line in out.splitlines()
                 if line.startswith(("bag:", "summary:", "figure:")))  # fmt: skip
    bag = tmp_path / lines["bag"].strip()
    assert bag.parent == tmp_path / "runs" and bag.name.startswith("demo_")
    assert (bag / "metadata.yaml").is_file() and list(bag.glob("*.mcap"))
    summary = json.loads((tmp_path / lines["summary"].strip()).read_text())
    # 4 s of the paper task: the first free phase, the approach and the landing on the floor,
    # then the floor's force regulated to nu_p
    assert summary["duration"] == pytest.approx(4.0)
    (round0,) = summary["rounds"]
    assert round0["finite"] and {"free", "approach", "impact", "constrained"} <= set(
        round0["phases"]
    ), (round0, summary.get("cycles"), out)
    cycle = summary["cycles"][0]
    assert cycle["active"] == ["floor"] and cycle["tau_0"] < cycle["t_0"] < cycle["t_f"] < 4.0
    assert round0["lambda_vs_nu_p"]["floor"]["max_rel_error"] < 0.05, round0
    figures = [tmp_path / line.split(":", 1)[1].strip() for line in out.splitlines()
               if line.startswith("figure:")]  # fmt: skip
    assert len(figures) >= 5, out
    assert all(f.suffix == ".png" and f.stat().st_size > 1000 for f in figures), out
