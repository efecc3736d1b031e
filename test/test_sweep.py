"""`flexjoint sweep` on Dask: a LocalCluster of one worker and a real `dask scheduler` + two
`dask worker` processes on localhost give one table, equal to the runs made one by one as
`flexjoint run` makes them; a run with an out-of-range value is a row with its error;
`--resume` after a kill gives the table of an uninterrupted sweep.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from flexjoint_common.constraints import HalfPlaneSet
from flexjoint_common.overrides import apply_overrides
from flexjoint_control.headless.plant_overrides import plant_overrides
from flexjoint_control.headless.runner import load_run_config, simulate
from flexjoint_tools.cli import main
from flexjoint_tools.metrics import RunArrays, run_metrics
from flexjoint_tools.report import summarize
from flexjoint_tools.run_arrays import read_run_arrays
from flexjoint_tools.sweep import WarmKernels, batch_size, expand, load_spec, run_sweep

ROOT = Path(__file__).resolve().parents[1]
BASE = ROOT / "config" / "paper.yaml"
DURATION = 3.0  # free motion, the approach, the first impact and the floor contact
# 4 x 2 = 8 runs; gamma_1 = -1 is out of range (two rows with their error); a plant-only key
SPEC = f"""/**:
  ros__parameters:
    sweep:
      base: {BASE}
      duration: {DURATION}
      grid:
        control.gamma_1: [-1.0, 5.0, 10.0, 20.0]
        plant.arm.stiffness[0]: [2000.0, 1500.0]
"""
# longer, for a kill midway: 16 runs of 4 s
RESUME_SPEC = f"""/**:
  ros__parameters:
    sweep:
      base: {BASE}
      duration: 4.0
      grid:
        control.K_f: [0.25, 0.5, 1.0, 2.0]
      random:
        seed: 3
        samples: 4
        keys:
          control.gamma_2: {{uniform: [0.5, 2.0]}}
"""


def _write(tmp: Path, name: str, text: str) -> Path:
    path = tmp / name
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def spec_path(tmp_path_factory) -> Path:
    return _write(tmp_path_factory.mktemp("spec"), "small.yaml", SPEC)


@pytest.fixture(scope="module")
def scheduler(tmp_path_factory):
    """A real `dask scheduler` and two `dask worker` processes on localhost."""
    tmp = tmp_path_factory.mktemp("dask")
    info = tmp / "scheduler.json"
    base = [sys.executable, "-m", "dask"]
    procs = [subprocess.Popen([*base, "scheduler", "--host", "127.0.0.1", "--port", "0",
                               "--no-dashboard", "--scheduler-file", str(info)],
                              cwd=tmp, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        deadline = time.monotonic() + 60
        while not info.is_file() or not info.read_text().strip():
            assert procs[0].poll() is None and time.monotonic() < deadline, "no scheduler"
            time.sleep(0.1)
        address = json.loads(info.read_text())["address"]
        for i in range(2):
            procs.append(subprocess.Popen(
                [*base, "worker", address, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                 "--host", "127.0.0.1", "--local-directory", str(tmp / f"w{i}")],
                cwd=tmp, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        from dask.distributed import Client

        with Client(address, timeout=30) as client:
            client.wait_for_workers(2, timeout=90)
        yield address
    finally:  # the workers first (they close their connection), then the scheduler
        for p in reversed(procs):
            p.terminate()
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def _table(path: Path):
    return pq.read_table(path).drop_columns(["wall_time"])


def _same(x, y) -> bool:
    return x == y or (isinstance(x, float) and isinstance(y, float) and math.isnan(x)
                      and math.isnan(y))


def assert_tables_equal(a, b) -> None:
    assert a.schema == b.schema
    for name in a.column_names:
        xa, xb = a.column(name).to_pylist(), b.column(name).to_pylist()
        assert all(_same(x, y) for x, y in zip(xa, xb, strict=True)), (name, xa, xb)


def single_run(values: tuple, duration: float) -> dict:
    """A run made alone: `flexjoint run --set KEY=VALUE ... --plant-set KEY=VALUE ...` (its
    loading and loop, in process); the metrics of its arrays."""
    sets = [f"{k}={json.dumps(v)}" for k, v in values if not k.startswith("plant.")]
    plant = [f"{k[len('plant.'):]}={json.dumps(v)}" for k, v in values if k.startswith("plant.")]
    try:
        cfg = plant_overrides(load_run_config(apply_overrides(BASE, sets)), plant)
    except ValueError as exc:  # ConfigError: what `flexjoint run` prints before exit 2
        return {"status": "error", "error": f"configuration error: {exc}"}
    res = simulate(cfg, duration)
    hp = HalfPlaneSet.from_params(cfg.control.constraints)
    ra = RunArrays.from_result(res, hp.names, hp.normals, hp.offsets,
                               cfg.control.task.circle.period)
    status = res.status if res.status in ("ok", "timeout") else "failed"
    return {"status": status, "error": res.message, "t_end": float(res.t[-1]),
            **run_metrics(ra, np.asarray(cfg.control.control.nu_p))}


@pytest.fixture(scope="module")
def local_table(spec_path, tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "out"
    res = run_sweep(load_spec(spec_path), out, workers=1, progress=False,
                    plots=False)  # 2 on the other
    assert (res.total, res.ran, res.counts) == (8, 8, {"ok": 6, "timeout": 0, "failed": 0,
                                                       "error": 2, "lost": 0})
    return out


def test_local_and_distributed_tables_equal_the_single_runs(local_table, spec_path, scheduler,
                                                            tmp_path):
    out = tmp_path / "dist"
    proc = subprocess.run([sys.executable, "-m", "flexjoint_tools.cli", "sweep",
                           str(spec_path), "--scheduler", scheduler, "--out", str(out),
                           "--quiet"], capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr
    assert "8 run): 6 ok, 0 timeout, 0 failed, 2 errors, 0 lost" in proc.stdout
    local, dist = _table(local_table / "table.parquet"), _table(out / "table.parquet")
    assert_tables_equal(local, dist)
    assert (out / "table.csv").read_text().count("\n") == 9
    rows = dist.to_pylist()
    assert [r["run"] for r in rows] == list(range(8))
    tasks = expand(load_spec(spec_path))
    metric_cols = [c for c in dist.column_names if c not in ("run", "run_id", "status", "error",
                   "control.gamma_1", "plant.arm.stiffness[0]")]
    for task, row in zip(tasks, rows, strict=True):
        assert (row["control.gamma_1"], row["plant.arm.stiffness[0]"]) == tuple(
            v for _, v in task.values)
        ref = single_run(task.values, DURATION)
        assert row["status"] == ref["status"] and row["error"] == ref["error"], (row, ref)
        for c in metric_cols:
            assert _same(row[c], ref.get(c)), (task.index, c, row[c], ref.get(c))
    bad = [r for r in rows if r["control.gamma_1"] == -1.0]
    assert len(bad) == 2 and all("control.gamma_1: must be > 0" in r["error"] for r in bad)
    ok = [r for r in rows if r["status"] == "ok"]
    assert all(r["V_tau0_r0_floor"] > 0 and r["impacts_r0_floor"] >= 1 for r in ok)
    # the plant-only key reaches the plant alone: same gains, other stiffness, other motion
    by = {(r["control.gamma_1"], r["plant.arm.stiffness[0]"]): r for r in ok}
    assert by[(10.0, 2000.0)]["V_tau0_r0_floor"] != by[(10.0, 1500.0)]["V_tau0_r0_floor"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == {"ok": 6, "timeout": 0, "failed": 0, "error": 2, "lost": 0}
    assert summary["worst"][0]["status"] == "error" and summary["best"][0]["status"] == "ok"
    assert (out / "plots.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_plugin_quiets_the_workers_for_the_sweep_and_gives_them_back(scheduler):
    """On the real workers: while registered, the profiler is paused and the monitors run each
    second; the sweep unregisters it at the end (another's cluster), which restores both."""
    from dask.distributed import Client

    from flexjoint_tools.sweep import PROFILER_CALLBACKS, SLOW_CALLBACKS, SLOW_MONITOR_MS

    def _callbacks(dask_worker) -> dict:  # (nested: sent by value, the workers lack this file)
        cbs = dask_worker.periodic_callbacks
        return {k: (pc.is_running(), pc.callback_time) for k, pc in cbs.items()}

    with Client(scheduler, timeout=30) as client:
        before = client.run(_callbacks)
        assert all(cb[k][0] for cb in before.values() for k in PROFILER_CALLBACKS)
        client.register_plugin(WarmKernels())
        during = client.run(_callbacks)
        client.unregister_worker_plugin(WarmKernels.name)
        after = client.run(_callbacks)
    for w, cb in during.items():
        assert not any(cb[k][0] for k in PROFILER_CALLBACKS), cb
        assert all(cb[k][1] == max(before[w][k][1], SLOW_MONITOR_MS) for k in SLOW_CALLBACKS)
    assert after == before


def test_batches_share_the_scheduler_work_and_keep_every_worker_busy() -> None:
    assert batch_size(200, 1) == 8 and batch_size(200, 2) == 8  # at most MAX_BATCH runs
    assert batch_size(16, 2) == 2  # 8 tasks, 4 a worker
    assert batch_size(8, 2) == 1 and batch_size(3, 4) == 1 and batch_size(0, 0) == 1


def test_one_real_flexjoint_run_gives_the_row(local_table, tmp_path, capsys):
    """`flexjoint run` on the command line, its bag through the report's reader and summary
    (`flexjoint report` without the figures): the row of the same parameters; the out-of-range
    value: exit 2 and the row's error."""
    rows = {(r["control.gamma_1"], r["plant.arm.stiffness[0]"]): r
            for r in pq.read_table(local_table / "table.parquet").to_pylist()}
    bag = tmp_path / "bag"
    proc = subprocess.run([sys.executable, "-m", "flexjoint_tools.cli", "run", "--duration",
                           str(DURATION), "--set", "control.gamma_1=10.0", "--bag", str(bag),
                           "--quiet"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    metrics = summarize(*read_run_arrays(bag))["metrics"]
    row = rows[(10.0, 2000.0)]
    assert metrics and all(_same(row[k], v) for k, v in metrics.items()), (row, metrics)
    capsys.readouterr()
    assert main(["run", "--duration", "0.1", "--no-bag", "--set", "control.gamma_1=-1.0"]) == 2
    err = capsys.readouterr().err
    assert rows[(-1.0, 2000.0)]["error"] in err


def test_resume_after_a_kill_gives_the_same_table(scheduler, tmp_path):
    spec_path = _write(tmp_path, "resume.yaml", RESUME_SPEC)
    spec = load_spec(spec_path)
    total = len(expand(spec))
    assert total == 16
    full = tmp_path / "full"
    run_sweep(spec, full, scheduler=scheduler, progress=False, plots=False)
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "flexjoint_tools.cli", "sweep", str(spec_path), "--scheduler",
           scheduler, "--out", str(out), "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    journal = out / "journal.jsonl"
    deadline = time.monotonic() + 120
    try:
        while not (journal.is_file() and journal.read_text().count("\n") >= 3):
            assert proc.poll() is None and time.monotonic() < deadline, "sweep ended early"
            time.sleep(0.002)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    done = journal.read_text().count("\n")
    assert 3 <= done < total, done
    assert main(["sweep", str(spec_path), "--scheduler", scheduler, "--out", str(out),
                 "--quiet"]) == 2  # no silent overwrite: --resume or another --out
    res = run_sweep(spec, out, scheduler=scheduler, resume=True, progress=False, plots=False)
    assert res.skipped >= done and res.skipped + res.ran == total
    assert not journal.exists()
    assert_tables_equal(_table(full / "table.parquet"), _table(out / "table.parquet"))


def test_spec_errors_exit_2_naming_the_key(tmp_path, capsys):
    cases = {
        "control.gama_1: [1.0, 2.0]": "sweep.grid.control.gama_1",
        "plant.control.gamma_1: [1.0]": "sweep.grid.plant.control.gamma_1",
        "'arm.stiffness[2]': [1.0]": "sweep.grid.arm.stiffness[2]",
        "control.K_f: {linspace: [0.1, 1.0]}": "sweep.grid.control.K_f.linspace",
    }
    for i, (line, key) in enumerate(cases.items()):
        spec = _write(tmp_path, f"bad{i}.yaml", SPEC.replace(
            "control.gamma_1: [-1.0, 5.0, 10.0, 20.0]", line))
        assert main(["sweep", str(spec), "--out", str(tmp_path / f"o{i}")]) == 2
        err = capsys.readouterr().err
        assert key in err and "Traceback" not in err, err
        assert not (tmp_path / f"o{i}").exists()


def test_phase_codes_are_the_phase_labels() -> None:
    """run_metrics' integer phases (phase_codes) name the samples as report's labels do."""
    from flexjoint_tools.metrics import PHASE_KINDS

    cfg = load_run_config(BASE)
    res = simulate(cfg, DURATION)
    hp = HalfPlaneSet.from_params(cfg.control.constraints)
    ra = RunArrays.from_result(res, hp.names, hp.normals, hp.offsets,
                               cfg.control.task.circle.period)  # fmt: skip
    labels, codes = ra.phase_at(), ra.phase_codes()
    assert set(labels.tolist()) == {"free", "approach", "impact", "constrained"}
    assert np.array_equal(labels, np.asarray(PHASE_KINDS)[codes])


def test_the_local_cluster_leaves_glibc_its_dynamic_mmap_threshold() -> None:
    """The sweep's LocalCluster: the nanny's other settings kept, MALLOC_TRIM_THRESHOLD_ not set
    (it would fix the mmap threshold and page every run's arrays in and out)."""
    from dask.distributed import Client

    from flexjoint_tools.sweep import local_cluster

    def env() -> tuple:  # (nested: sent by value)
        return os.environ.get("MALLOC_TRIM_THRESHOLD_"), os.environ.get("OMP_NUM_THREADS")

    with local_cluster(1) as cluster, Client(cluster) as client:
        assert list(client.run(env).values()) == [(None, "1")]


def test_the_cluster_workers_config_file_unsets_what_the_local_cluster_leaves_out() -> None:
    """config/dask (README: `DASK_CONFIG=config/dask dask worker ...`) does on a cluster what
    local_cluster does here: every GLIBC_TUNING key of the nanny's environment set to null."""
    import dask

    from flexjoint_tools.sweep import GLIBC_TUNING

    cfg = dask.config.collect(paths=[str(ROOT / "config" / "dask")], env={})
    env = cfg["distributed"]["nanny"]["pre-spawn-environ"]
    assert {k for k, v in env.items() if v is None} == set(GLIBC_TUNING)
