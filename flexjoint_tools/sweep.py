"""``flexjoint sweep SPEC``: parameter sweeps of headless runs on Dask distributed.

A spec (``config/sweep_example.yaml``) names a base parameter file, fixed overrides, the keys to
vary and how (``grid``: a product of value lists; ``zip``: lists varied together; ``random``:
draws with a seed), the duration, the law, the metrics to keep and the one that ranks the runs.
A key is a dotted parameter (``control.gamma_1``), one entry of a list (``arm.stiffness[0]``), or
``plant.KEY`` for the plant alone, as ``flexjoint run --plant-set KEY=VALUE`` (the controller
keeps the base model: a model error).

Each run is ``flexjoint run --no-bag`` with its overrides (the same loading and validation,
:func:`flexjoint_control.headless.runner.run_config`, and the same loop,
:func:`~flexjoint_control.headless.runner.simulate`), evaluated by
:func:`flexjoint_tools.metrics.run_metrics`, the functions of ``flexjoint report``. Runs execute
on Dask: a ``LocalCluster`` of processes (one per core) or the cluster of ``--scheduler``. Every
worker imports and compiles the kernels once (:class:`WarmKernels`) and keeps the task plan it
built last (most sweeps vary gains, which leave the plan unchanged); a run writes no bag unless
asked.

The output directory holds ``table.parquet`` and ``table.csv`` (one row per run in run order;
identical on one worker or many, but for ``wall_time``), ``journal.jsonl`` while the sweep runs
(each finished row, appended at once: ``--resume`` after a kill loses nothing), ``summary.json``,
PNG plots and, on request, bags. A run that raises is a row with its error.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import dataclasses
import hashlib
import itertools
import json
import math
import os
import re
import signal
import sys
import tempfile
import time
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from flexjoint_common.config import default_config_path
from flexjoint_common.overrides import assign
from flexjoint_common.schema import ConfigError, build_section, param, read_param_file
from flexjoint_tools.metrics import METRIC_FAMILIES, metric_family

__all__ = [
    "RunTask",
    "SweepSpec",
    "WarmKernels",
    "add_arguments",
    "batch_size",
    "execute",
    "execute_batch",
    "expand",
    "load_spec",
    "local_cluster",
    "run",
    "run_sweep",
]

PLANT_PREFIX = "plant."
TABLE, CSV, JOURNAL, SUMMARY = "table.parquet", "table.csv", "journal.jsonl", "summary.json"
#: integer-valued metric families (the others are floats, NaN where there is no sample)
INT_FAMILIES = ("impacts", "rounds_completed", "saturations", "non_finite")
#: the metrics drawn against the varied keys (those kept, besides ``rank_by``)
PLOTTED = ("lambda_error_max", "penetration_max", "rounds_completed")
CHECKPOINT_PERIOD = 2.0  # s between rewrites of the table while the sweep runs
MAX_BATCH = 8  # runs per Dask task at most (:func:`batch_size`)
#: what Dask's nanny sets in a worker's environment and the LocalCluster of a sweep leaves out:
#: a fixed trim threshold also fixes glibc's mmap threshold at 128 KiB, so every array of a
#: run's samples (60 000 x 8 bytes) is mmapped, faulted in and unmapped: the metrics took 2.4x
#: their time (8.7 against 3.6 ms a run)
GLIBC_TUNING = ("MALLOC_TRIM_THRESHOLD_",)
BATCHES_PER_WORKER = 4  # Dask tasks per worker at least, when there are runs enough
#: a row's status: finished ok; finished with a t_f forced at the bound on I_k (the run's
#: ``timeout``); stopped by itself (``stuck``, a non-finite command: the row's ``error``);
#: raised (configuration error, exception: the row's ``error``); lost with its worker
STATUSES = ("ok", "timeout", "failed", "error", "lost")


# -- the spec ------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class KeyValues:
    """A mapping ``KEY: value or generator`` of the spec (keys checked when the spec loads)."""

    items: tuple[tuple[str, Any], ...] = ()

    @classmethod
    def from_params(cls, data: Any, key: str) -> KeyValues:
        if data is None:
            return cls()
        if not isinstance(data, Mapping):
            raise ConfigError(key, "expected a mapping KEY: VALUE")
        for k in data:
            if not isinstance(k, str):
                raise ConfigError(f"{key}.{k}", "not a parameter key (a.b.c or a.b.c[i])")
        return cls(tuple((str(k), v) for k, v in data.items()))


@dataclass(frozen=True, slots=True, kw_only=True)
class RandomParams:
    """Random draws: every key drawn ``samples`` times from its distribution, seeded."""

    seed: int = param(doc="seed of numpy's default generator (PCG64)", ge=0)
    samples: int = param(doc="number of draws (one axis of the product)", ge=1)
    keys: KeyValues = param(KeyValues(), doc="KEY: {uniform | loguniform | normal: [a, b]} "
                            "or {choice: [values]}")  # fmt: skip


@dataclass(frozen=True, slots=True, kw_only=True)
class SweepParams:
    """The ``sweep`` section of a spec."""

    base: str = param("", doc="parameter file of every run, relative to the spec "
                      "(default: the shipped paper.yaml)")  # fmt: skip
    duration: float = param(doc="simulated time of each run", unit="s", gt=0.0)
    law: str | None = param(None, doc="control law (default: control.law of each run)",
                            choices=("flexible", "rigid"))  # fmt: skip
    set: KeyValues = param(KeyValues(), doc="fixed overrides of every run, KEY: VALUE")
    grid: KeyValues = param(KeyValues(), doc="KEY: [values] or {linspace | geomspace: "
                            "[first, last, n]}: the product of all")  # fmt: skip
    zip: KeyValues = param(KeyValues(), doc="KEY: [values], lists of one length varied "
                           "together (one axis)")  # fmt: skip
    random: RandomParams | None = param(None, doc="random draws (one axis)")
    metrics: tuple[str, ...] = param(tuple(METRIC_FAMILIES), doc="metric families kept",
                                     min_len=1)  # fmt: skip
    rank_by: str = param("tip_error_free_rms", doc="metric ranking the runs (lower is better)")


@dataclass(frozen=True, slots=True)
class SweepSpec:
    """A loaded, validated spec: the base parameters and the runs' axes."""

    path: Path
    params: SweepParams
    base_path: Path
    base: dict[str, Any]  # the base file's ros__parameters with ``set`` applied
    axes: tuple[tuple[tuple[str, ...], tuple[tuple[Any, ...], ...]], ...]  # (keys, rows)

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(k for keys, _ in self.axes for k in keys)


@dataclass(frozen=True, slots=True)
class RunTask:
    """One run as shipped to a worker: its parameters and plant-only overrides, plain data."""

    index: int
    run_id: str
    values: tuple[tuple[str, Any], ...]
    params: dict[str, Any]
    plant: tuple[tuple[str, Any], ...]  # KEY, value for the plant alone (``plant.`` stripped)
    duration: float
    law: str | None
    bag: str | None = None
    error: str | None = None  # an override that could not be applied (the row says it)


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate a spec; ConfigError naming the key (exit 2) if anything is wrong."""
    path = Path(path)
    doc = read_param_file(path)
    for k in doc:
        if k != "sweep":
            raise ConfigError(str(k), "unknown section of a sweep spec (known: sweep)")
    sp: SweepParams = build_section(SweepParams, doc.get("sweep"), "sweep")
    for fam in sp.metrics:
        if fam not in METRIC_FAMILIES:
            raise ConfigError("sweep.metrics", f"unknown metric '{fam}' (known: "
                              f"{', '.join(METRIC_FAMILIES)})")  # fmt: skip
    if metric_family(sp.rank_by) not in sp.metrics:
        raise ConfigError("sweep.rank_by", f"'{sp.rank_by}' is not a kept metric (of "
                          f"sweep.metrics: {', '.join(sp.metrics)})")  # fmt: skip
    base_path = (path.parent / sp.base) if sp.base else default_config_path()
    base = read_param_file(base_path)
    for k, v in sp.set.items:
        try:
            _assign(base, k, v)
        except ConfigError as exc:
            raise ConfigError(f"sweep.set.{k}", exc.reason) from None
    axes: list[tuple[tuple[str, ...], tuple[tuple[Any, ...], ...]]] = []
    for k, v in sp.grid.items:
        axes.append(((k,), tuple((x,) for x in _grid_values(v, f"sweep.grid.{k}"))))
    if sp.zip.items:
        cols = [_listed(v, f"sweep.zip.{k}") for k, v in sp.zip.items]
        if len({len(c) for c in cols}) != 1:
            raise ConfigError("sweep.zip", "the lists must have one length, got "
                              + ", ".join(str(len(c)) for c in cols))  # fmt: skip
        axes.append((tuple(k for k, _ in sp.zip.items), tuple(zip(*cols, strict=True))))
    if sp.random is not None and sp.random.keys.items:
        axes.append(_random_axis(sp.random))
    keys = [k for ks, _ in axes for k in ks]
    dup = sorted({k for k in keys if keys.count(k) > 1})
    if dup:
        raise ConfigError("sweep", f"key(s) varied twice: {', '.join(dup)}")
    if not axes:
        raise ConfigError("sweep", "nothing varied: give grid, zip or random keys")
    sections = {k: f"sweep.{name}.{k}" for name, kv in (("grid", sp.grid), ("zip", sp.zip),
                ("random.keys", sp.random.keys if sp.random else KeyValues())) for k, _ in kv.items}
    for ks, rows in axes:
        for i, k in enumerate(ks):
            try:
                _check_key(base, k, rows[0][i])
            except ConfigError as exc:
                raise ConfigError(sections[k], exc.reason) from None
    return SweepSpec(path, sp, base_path, base, tuple(axes))


def _listed(v: Any, key: str) -> list[Any]:
    if not isinstance(v, list) or not v:
        raise ConfigError(key, "expected a non-empty list of values")
    return v


def _grid_values(v: Any, key: str) -> list[Any]:
    if isinstance(v, Mapping):
        if len(v) != 1 or next(iter(v)) not in ("linspace", "geomspace"):
            raise ConfigError(key, "expected a list, {linspace: [first, last, n]} or "
                              "{geomspace: [first, last, n]}")  # fmt: skip
        kind, arg = next(iter(v.items()))
        ok = (isinstance(arg, list) and len(arg) == 3 and all(_number(x) for x in arg[:2])
              and isinstance(arg[2], int) and not isinstance(arg[2], bool) and arg[2] >= 1)
        if not ok or (kind == "geomspace" and (arg[0] <= 0 or arg[1] <= 0)):
            raise ConfigError(f"{key}.{kind}", "expected [first, last, n] (n >= 1 an integer"
                              + (", first and last > 0)" if kind == "geomspace" else ")"))
        fn = np.linspace if kind == "linspace" else np.geomspace
        return [float(x) for x in fn(float(arg[0]), float(arg[1]), arg[2])]
    return _listed(v, key)


def _number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _random_axis(rp: RandomParams) -> tuple[tuple[str, ...], tuple[tuple[Any, ...], ...]]:
    """Each key's ``samples`` draws in key order from one generator (a key added at the end
    leaves the earlier keys' draws unchanged)."""
    rng = np.random.default_rng(rp.seed)
    cols = []
    for k, dist in rp.keys.items:
        key = f"sweep.random.keys.{k}"
        if not isinstance(dist, Mapping) or len(dist) != 1:
            raise ConfigError(key, "expected one of {uniform | loguniform | normal: [a, b]}, "
                              "{choice: [values]}")  # fmt: skip
        kind, arg = next(iter(dist.items()))
        if kind == "choice":
            vals = _listed(arg, f"{key}.choice")
            cols.append([vals[int(i)] for i in rng.integers(0, len(vals), rp.samples)])
            continue
        if kind not in ("uniform", "loguniform", "normal"):
            raise ConfigError(key, f"unknown distribution '{kind}' (uniform, loguniform, "
                              "normal, choice)")  # fmt: skip
        if not (isinstance(arg, list) and len(arg) == 2 and all(_number(x) for x in arg)):
            raise ConfigError(f"{key}.{kind}", "expected [a, b] (two numbers)")
        a, b = float(arg[0]), float(arg[1])
        if kind == "uniform" and not a < b:
            raise ConfigError(f"{key}.{kind}", f"expected a < b, got [{a:g}, {b:g}]")
        if kind == "loguniform" and not 0 < a < b:
            raise ConfigError(f"{key}.{kind}", f"expected 0 < a < b, got [{a:g}, {b:g}]")
        if kind == "normal" and not b > 0:
            raise ConfigError(f"{key}.{kind}", f"expected [mean, std > 0], got [{a:g}, {b:g}]")
        if kind == "uniform":
            x = rng.uniform(a, b, rp.samples)
        elif kind == "loguniform":
            x = np.exp(rng.uniform(math.log(a), math.log(b), rp.samples))
        else:
            x = rng.normal(a, b, rp.samples)
        cols.append([float(v) for v in x])
    return tuple(k for k, _ in rp.keys.items), tuple(zip(*cols, strict=True))


# -- overrides on the parameters -----------------------------------------------------------------
def _split(key: str) -> tuple[bool, str]:
    """(plant only, the parameter key)."""
    plant = key.startswith(PLANT_PREFIX)
    return plant, key[len(PLANT_PREFIX) :] if plant else key


def _assign(params: dict[str, Any], key: str, value: Any) -> None:
    """:func:`flexjoint_common.overrides.assign` of a spec key (``plant.`` stripped) and a copy
    of its value."""
    assign(params, _split(key)[1], copy.deepcopy(value))


def _check_key(base: dict[str, Any], key: str, value: Any) -> None:
    """A varied key must name a parameter: a typo is a spec error (exit 2), not a sweep of
    failed runs; an out-of-range value is the run's error (a row)."""
    from flexjoint_control.headless.plant_overrides import PLANT_SECTIONS
    from flexjoint_control.headless.runner import check_params

    plant, name = _split(key)
    section = name.split(".")[0]
    if plant and section not in PLANT_SECTIONS:
        raise ConfigError(key, f"'{section}' is not a plant section (plant sections: "
                          f"{', '.join(PLANT_SECTIONS)})")  # fmt: skip
    trial = copy.deepcopy(base)
    _assign(trial, key, value)
    try:
        _load(base, ((name, value),)) if plant else check_params(trial)
    except ConfigError as exc:
        if exc.reason.startswith("unknown"):
            raise ConfigError(key, f"not a parameter: {exc}") from None


def expand(spec: SweepSpec, bags: Path | None = None) -> list[RunTask]:
    """The runs of a spec in order (the product of its axes, the first varying slowest)."""
    law = spec.params.law
    tasks = []
    for index, combo in enumerate(itertools.product(*(rows for _, rows in spec.axes))):
        values = tuple((k, v) for (ks, _), row in zip(spec.axes, combo, strict=True)
                       for k, v in zip(ks, row, strict=True))  # fmt: skip
        params = copy.deepcopy(spec.base)
        plant = tuple((_split(k)[1], v) for k, v in values if k.startswith(PLANT_PREFIX))
        error = None
        try:
            for k, v in values:
                if not k.startswith(PLANT_PREFIX):
                    _assign(params, k, v)
        except ConfigError as exc:
            error = f"configuration error: {exc}"
        ident = json.dumps([params, plant, spec.params.duration, law], sort_keys=True)
        run_id = hashlib.sha256(ident.encode()).hexdigest()[:16]
        bag = None if bags is None else str(bags / f"run_{index:04d}")
        tasks.append(RunTask(index, run_id, values, params, plant, spec.params.duration, law,
                             bag, error))  # fmt: skip
    return tasks


# -- a run, on a worker --------------------------------------------------------------------------
_LAST_PLAN: list[Any] = [None]  # this process's last task plan (reused while it fits)


def _load(params: dict[str, Any], plant: tuple[tuple[str, Any], ...]):
    """:func:`~flexjoint_control.headless.runner.run_config` of a run's parameters, with the
    plan of the previous run on this worker when arm, constraints and task are equal (most
    sweeps vary gains); the plant-only keys through ``plant_overrides`` (what ``flexjoint run
    --plant-set`` calls), which reads the run's parameters from a file."""
    from flexjoint_control.headless.plant_overrides import plant_overrides
    from flexjoint_control.headless.runner import run_config

    cfg = run_config(params, _LAST_PLAN[0])
    _LAST_PLAN[0] = cfg.plan
    if plant:
        with tempfile.TemporaryDirectory(prefix="flexjoint_sweep_") as tmp:
            path = Path(tmp) / "run.yaml"
            path.write_text(yaml.safe_dump({"/**": {"ros__parameters": params}}))
            cfg = plant_overrides(dataclasses.replace(cfg, path=path), dict(plant))
        cfg = dataclasses.replace(cfg, path=None)
    return cfg


def execute(task: RunTask) -> dict[str, Any]:
    """Run one task and return its row (never raises: an error is the row's ``error``)."""
    t0 = time.perf_counter()
    row: dict[str, Any] = {"run": task.index, "run_id": task.run_id, "status": "error",
                           "error": task.error or ""}  # fmt: skip
    if task.error is None:
        try:
            row.update(_execute(task))
        except ConfigError as exc:
            row["error"] = f"configuration error: {exc}"
        except Exception as exc:  # a run that raises is a row, never a lost sweep
            row["error"] = f"{type(exc).__name__}: {exc}"
    row["wall_time"] = time.perf_counter() - t0
    return row


def execute_batch(tasks: Sequence[RunTask]) -> list[dict[str, Any]]:
    """:func:`execute` of several runs, one Dask task (the scheduler's and the client's work
    per task, a few ms, spread over the batch)."""
    return [execute(t) for t in tasks]


def batch_size(runs: int, workers: int) -> int:
    """Runs per Dask task: about :data:`BATCHES_PER_WORKER` tasks a worker (load balance, a
    progress bar that moves), at most :data:`MAX_BATCH` runs (what a killed worker loses)."""
    return max(1, min(MAX_BATCH, runs // (BATCHES_PER_WORKER * max(workers, 1))))


def _execute(task: RunTask) -> dict[str, Any]:
    from flexjoint_common.constraints import HalfPlaneSet
    from flexjoint_control.headless.runner import simulate
    from flexjoint_tools.metrics import RunArrays, run_metrics

    cfg = _load(task.params, task.plant)
    sink = None
    if task.bag is not None:
        from flexjoint_control.headless.recording import BagSink

        sink = BagSink.open(Path(task.bag), cfg)
    try:
        res = simulate(cfg, task.duration, law=task.law, sink=sink)
    finally:
        if sink is not None:
            sink.close()
    cc = cfg.control
    hp = HalfPlaneSet.from_params(cc.constraints)
    ra = RunArrays.from_result(res, hp.names, hp.normals, hp.offsets, cc.task.circle.period)
    status = res.status if res.status in ("ok", "timeout") else "failed"
    out: dict[str, Any] = {"status": status,
                           "error": res.message, "t_end": float(res.t[-1])}  # fmt: skip
    out.update(run_metrics(ra, np.asarray(cc.control.nu_p, dtype=float)))
    return out


try:
    from distributed.diagnostics.plugin import WorkerPlugin
except ImportError:  # distributed not installed: `flexjoint sweep` says so when it starts
    WorkerPlugin = object  # type: ignore[assignment,misc]


#: the worker's statistical profiler: every 10 ms it takes the GIL from the run's thread to walk
#: its stack (``distributed.worker.profile``), about 7 % of a run's CPU; paused during a sweep
PROFILER_CALLBACKS = ("profile", "profile-cycle")
#: the worker's event-loop monitors (tick 20 ms, memory 100 ms, system 500 ms): about 5 % of a
#: core between them, taken from the run's thread; run every SLOW_MONITOR_MS during a sweep
SLOW_CALLBACKS = ("tick", "memory_monitor", "monitor")
SLOW_MONITOR_MS = 1000.0


class WarmKernels(WorkerPlugin):
    """Imports and compiles (or loads from numba's cache) every kernel once per worker process,
    so that no run pays it (:func:`flexjoint_common.jit.warm_up`); pauses the worker's profiler
    (:data:`PROFILER_CALLBACKS`) and slows its monitors (:data:`SLOW_CALLBACKS`) until the sweep
    removes the plugin (teardown restores them)."""

    name = "flexjoint-warm-kernels"

    def setup(self, worker: Any) -> None:
        from flexjoint_common import jit

        jit.warm_up()
        callbacks = getattr(worker, "periodic_callbacks", {})
        self._paused = [callbacks[k] for k in PROFILER_CALLBACKS
                        if k in callbacks and callbacks[k].is_running()]  # fmt: skip
        for pc in self._paused:
            pc.stop()
        self._slowed = [(pc, pc.callback_time) for k in SLOW_CALLBACKS
                        if (pc := callbacks.get(k)) is not None]  # fmt: skip
        for pc, period in self._slowed:
            pc.callback_time = max(period, SLOW_MONITOR_MS)

    def teardown(self, worker: Any) -> None:
        for pc in getattr(self, "_paused", ()):
            pc.start()
        for pc, period in getattr(self, "_slowed", ()):
            pc.callback_time = period


# -- the table -----------------------------------------------------------------------------------
def _metric_order(col: str) -> tuple:
    fam = metric_family(col)
    rank = list(METRIC_FAMILIES).index(fam) if fam else len(METRIC_FAMILIES)
    m = re.match(r"^\w+?_r(\d+)_(.*)$", col) if fam in ("V_tau0", "impacts") else None
    return (rank, 0, int(m[1]), m[2]) if m else (rank, 1 if fam in ("V_tau0", "impacts") else -1,
                                                 0, col)  # fmt: skip


def _columns(spec: SweepSpec, rows: Sequence[dict[str, Any]]) -> list[str]:
    """Run, identity, status, the varied keys, the kept metrics (canonical order), wall time."""
    kept = set(spec.params.metrics)
    metrics = sorted({c for r in rows for c in r if metric_family(c) in kept}, key=_metric_order)
    return ["run", "run_id", "status", "error", *spec.keys, "t_end", *metrics, "wall_time"]


def _column_type(name: str, spec: SweepSpec):
    import pyarrow as pa

    if name in ("run",):
        return pa.int64()
    if name in ("run_id", "status", "error"):
        return pa.string()
    if name in spec.keys:
        rows = [r for ks, rs in spec.axes if name in ks for r in rs]
        i = next(ks.index(name) for ks, _ in spec.axes if name in ks)
        return pa.float64() if all(_number(r[i]) for r in rows) else pa.string()
    if metric_family(name) in INT_FAMILIES:
        return pa.int64()
    return pa.float64()


def build_table(spec: SweepSpec, tasks: Sequence[RunTask], rows: Mapping[int, dict[str, Any]]):
    """The pyarrow table of the finished rows, in run order."""
    import pyarrow as pa

    ordered = [rows[t.index] | dict(t.values) for t in tasks if t.index in rows]
    cols = _columns(spec, ordered)
    arrays = {}
    for c in cols:
        tp = _column_type(c, spec)
        vals = [r.get(c) for r in ordered]
        if tp == pa.string():
            vals = [v if v is None or isinstance(v, str) else json.dumps(v) for v in vals]
        arrays[c] = pa.array(vals, type=tp)
    meta = {"flexjoint.sweep.spec": str(spec.path), "flexjoint.sweep.runs": str(len(tasks))}
    return pa.table(arrays, metadata=meta)


def _write_table(out: Path, table) -> None:
    import pyarrow.csv as pcsv
    import pyarrow.parquet as pq

    for name, write in ((TABLE, pq.write_table), (CSV, pcsv.write_csv)):
        tmp = out / f".{name}.tmp"
        write(table, tmp)
        os.replace(tmp, out / name)


def _read_done(out: Path, tasks: Sequence[RunTask]) -> dict[int, dict[str, Any]]:
    """Rows of an earlier sweep into ``out`` (table, then journal) that match a run of
    ``tasks`` (same index and parameters) and did not get lost with a worker."""
    import pyarrow.parquet as pq

    found: list[dict[str, Any]] = []
    if (out / TABLE).is_file():
        found += pq.read_table(out / TABLE).to_pylist()
    if (out / JOURNAL).is_file():
        for line in (out / JOURNAL).read_text().splitlines():
            try:
                found.append(json.loads(line))
            except ValueError:  # the line a kill cut short
                continue
    ids = {t.index: t.run_id for t in tasks}
    done = {}
    for r in found:
        if ids.get(r.get("run")) == r.get("run_id") and r.get("status") != "lost":
            done[r["run"]] = {k: v for k, v in r.items() if metric_family(k) is not None
                              or k in ("run", "run_id", "status", "error", "t_end",
                                       "wall_time")}  # fmt: skip
    return done


# -- the sweep -----------------------------------------------------------------------------------
@dataclass
class SweepOutcome:
    out: Path
    total: int
    ran: int
    skipped: int
    counts: dict[str, int] = field(default_factory=dict)
    summary: Path | None = None
    plots: list[Path] = field(default_factory=list)
    interrupted: bool = False


def _client(scheduler: str | None, workers: int | None):
    """A Dask client: of the cluster at ``scheduler``, or of a new LocalCluster of processes."""
    try:
        from dask.distributed import Client
    except ImportError as exc:
        raise ConfigError("", f"Dask distributed is not installed ({exc}); pip install -r "
                          "requirements.txt") from None  # fmt: skip
    if scheduler:
        try:
            client = Client(scheduler, timeout=15)
        except (OSError, TimeoutError, ValueError) as exc:
            raise ConfigError("--scheduler", f"cannot connect to {scheduler}: {exc}") from None
        if workers:
            client.wait_for_workers(workers, timeout=60)
        return client, None
    cluster = local_cluster(workers or len(os.sched_getaffinity(0)) or 1)
    return Client(cluster), cluster


def local_cluster(n: int):
    """The LocalCluster of a sweep: ``n`` single-threaded worker processes on localhost, no
    dashboard (the scheduler's HTTP routes on a free port, not 8787), without the nanny's
    :data:`GLIBC_TUNING`."""
    import logging

    import dask
    from dask.distributed import LocalCluster

    env = {k: v for k, v in dask.config.get("distributed.nanny.pre-spawn-environ").items()
           if k not in GLIBC_TUNING}  # fmt: skip
    with dask.config.set({"distributed.nanny.pre-spawn-environ": env}):
        return LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                            dashboard_address=None, silence_logs=logging.ERROR,
                            scheduler_kwargs={"dashboard_address": "127.0.0.1:0"})  # fmt: skip


def run_sweep(
    spec: SweepSpec,
    out: Path,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    resume: bool = False,
    bags: str | None = None,
    progress: bool = True,
    plots: bool = True,
) -> SweepOutcome:
    """Run every run of ``spec`` not already in ``out`` (with ``resume``); write the table,
    the summary and (``plots``) the plots. ``bags``: ``"all"`` records every run, ``"N"`` the
    N worst (run again with a bag once the table is complete)."""
    worst_bags = 0
    if bags not in (None, "all"):
        if not (bags.isdigit() and int(bags) >= 1):
            raise ConfigError("--bags", f"expected 'all' or a number of worst runs, got '{bags}'")
        worst_bags = int(bags)
    out.mkdir(parents=True, exist_ok=True)
    tasks = expand(spec, out / "bags" if bags == "all" else None)
    if not resume and any((out / f).exists() for f in (TABLE, JOURNAL)):
        raise ConfigError("--out", f"{out} holds a sweep already: --resume to continue it, or "
                          "another --out")  # fmt: skip
    rows = _read_done(out, tasks) if resume else {}
    todo = [t for t in tasks if t.index not in rows]
    outcome = SweepOutcome(out, len(tasks), len(todo), len(rows))
    (out / "spec.yaml").write_text(spec.path.read_text())
    if todo:
        outcome.interrupted = _run_tasks(spec, out, tasks, todo, rows, scheduler, workers,
                                         progress, worst_bags)  # fmt: skip
    table = build_table(spec, tasks, rows)
    _write_table(out, table)
    if not outcome.interrupted:
        (out / JOURNAL).unlink(missing_ok=True)
        outcome.summary, outcome.plots = _summarize(spec, out, table, plots)
    outcome.counts = {s: sum(1 for r in rows.values() if r["status"] == s) for s in STATUSES}
    return outcome


_STOP: list[int] = []  # the signals received while a sweep runs


def _on_signal(signum: int, frame: Any) -> None:
    _STOP.append(signum)


def _run_tasks(spec, out, tasks, todo, rows, scheduler, workers, progress, worst_bags) -> bool:
    """Submit ``todo`` to Dask, collect rows into ``rows`` as they finish (journal, periodic
    table); True if SIGINT/SIGTERM stopped it (the rows so far are kept)."""
    from dask.distributed import as_completed
    from tqdm import tqdm

    _STOP.clear()
    previous = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    client = cluster = bar = None
    try:
        client, cluster = _client(scheduler, workers)
        client.register_plugin(WarmKernels())  # returns once every worker has run it
        if _STOP:
            return True
        bar = tqdm(total=len(tasks), initial=len(rows), unit="run", desc="sweep",
                   file=sys.stderr, disable=not progress, dynamic_ncols=True)  # fmt: skip
        token = uuid.uuid4().hex[:8]  # this sweep's tasks, apart from another client's
        size = batch_size(len(todo), len(client.scheduler_info().get("workers", {})))
        batches = [todo[i:i + size] for i in range(0, len(todo), size)]
        by_key = {f"flexjoint-runs-{b[0].index}-{b[0].run_id}-{len(b)}-{token}": b
                  for b in batches}  # fmt: skip
        pending = as_completed(client.map(execute_batch, batches, key=list(by_key), pure=False))
        last = time.monotonic()
        with open(out / JOURNAL, "a") as journal:
            while not pending.is_empty():
                if _STOP:  # SIGINT / SIGTERM: the rows so far are kept, the rest dropped
                    return True
                batch = pending.next_batch(block=False)
                if not batch:
                    time.sleep(0.05)
                    continue
                for fut in batch:
                    runs = by_key[fut.key]
                    try:
                        done = fut.result()
                    except Exception as exc:  # the worker died (KilledWorker), cancelled, ...
                        why = f"{type(exc).__name__}: {exc}"
                        done = [{"run": t.index, "run_id": t.run_id, "status": "lost",
                                 "error": why} for t in runs]  # fmt: skip
                    fut.release()
                    for task, row in zip(runs, done, strict=True):
                        rows[task.index] = row
                        journal.write(json.dumps(row) + "\n")  # NaN as NaN
                    journal.flush()
                    bar.update(len(runs))
                if time.monotonic() - last > CHECKPOINT_PERIOD:
                    _write_table(out, build_table(spec, tasks, rows))
                    last = time.monotonic()
        if worst_bags:
            _record_worst(client, spec, out, tasks, rows, worst_bags)
        return False
    finally:
        if bar is not None:
            bar.close()
        for s, h in previous.items():
            signal.signal(s, h)
        if client is not None:
            if cluster is None and not _STOP:  # another's cluster: its workers' profiler back
                with contextlib.suppress(Exception):
                    client.unregister_worker_plugin(WarmKernels.name)
            client.close()
        if cluster is not None:
            cluster.close()


def _ranked(spec: SweepSpec, table) -> list[dict[str, Any]]:
    """Rows best first by ``rank_by``: finished runs by value, then NaN, failed, errors."""
    order = {s: i for i, s in enumerate(STATUSES)}
    key = spec.params.rank_by

    def score(r: dict[str, Any]) -> tuple:
        v = r.get(key)
        bad = v is None or (isinstance(v, float) and math.isnan(v))
        return (order.get(r["status"], 4), bad, 0.0 if bad else v, r["run"])

    return sorted(table.to_pylist(), key=score)


def _record_worst(client, spec, out, tasks, rows, k) -> None:
    """Run the k worst runs again with a bag (the runs are deterministic: same arrays)."""
    table = build_table(spec, tasks, rows)
    ran = ("ok", "timeout", "failed")
    worst = [r["run"] for r in _ranked(spec, table) if r["status"] in ran][-k:]
    again = [dataclasses.replace(tasks[i], bag=str(out / "bags" / f"run_{i:04d}")) for i in worst]
    for row in client.gather(client.map(execute, again, pure=False)):
        if row["status"] == "error":
            print(f"flexjoint sweep: bag of run {row['run']}: {row['error']}", file=sys.stderr)


# -- summary and plots ---------------------------------------------------------------------------
def _summarize(spec: SweepSpec, out: Path, table, plots: bool) -> tuple[Path, list[Path]]:
    ranked = _ranked(spec, table)
    key = spec.params.rank_by
    pick = [k for k in ("run", "status", *spec.keys, key) if k in table.column_names]
    n = min(3, len(ranked))
    summary = {
        "spec": str(spec.path),
        "runs": table.num_rows,
        "status": {s: sum(1 for r in ranked if r["status"] == s) for s in STATUSES},
        "rank_by": key,
        "best": [{k: r[k] for k in pick} for r in ranked[:n]],
        "worst": [{k: r[k] for k in pick} | {"error": r["error"]} for r in ranked[::-1][:n]],
    }
    path = out / SUMMARY
    path.write_text(json.dumps(summary, indent=2, default=str))
    return path, _plots(spec, out, table) if plots else []


def _plots(spec: SweepSpec, out: Path, table) -> list[Path]:
    """``plots.png``, a panel per metric (``rank_by`` and :data:`PLOTTED`) against the varied
    numeric keys: a line for one key, a heat map for two or more (the first two, the mean over
    the others), a scatter where the values of two keys form no grid (random draws)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = [k for k in spec.keys if table.schema.field(k).type == "double"]
    metrics = list(dict.fromkeys(m for m in (spec.params.rank_by, *PLOTTED)
                                 if m in table.column_names))  # fmt: skip
    if not keys or not metrics:
        return []
    data = {c: np.array([np.nan if v is None else v for v in table.column(c).to_pylist()],
                        dtype=float) for c in (*keys[:2], *metrics)}  # fmt: skip
    cols = min(2, len(metrics))
    rows = math.ceil(len(metrics) / cols)
    fig, axs = plt.subplots(rows, cols, figsize=(5.5 * cols, 4.2 * rows), squeeze=False)
    for ax in axs.flat[len(metrics) :]:
        ax.set_visible(False)
    for ax, m in zip(axs.flat, metrics, strict=False):
        x, y = data[keys[0]], data[m]
        ax.set_xlabel(keys[0])
        ax.set_title(m + (" (mean over the other keys)" if len(keys) > 2 else ""), fontsize=9)
        if len(keys) == 1:
            order = np.argsort(x, kind="stable")
            ax.plot(x[order], y[order], "o-")
            continue
        z = data[keys[1]]
        ux, uz = np.unique(x[np.isfinite(x)]), np.unique(z[np.isfinite(z)])
        if len(ux) * len(uz) <= len(x) and max(len(ux), len(uz)) <= 40:
            grid = np.full((len(uz), len(ux)), np.nan)
            for i, a in enumerate(ux):
                for j, b in enumerate(uz):
                    sel = (x == a) & (z == b) & np.isfinite(y)
                    if sel.any():
                        grid[j, i] = y[sel].mean()
            im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis")
            ax.set_xticks(range(len(ux)), [f"{v:.3g}" for v in ux], rotation=45)
            ax.set_yticks(range(len(uz)), [f"{v:.3g}" for v in uz])
        else:
            im = ax.scatter(x, z, c=y, cmap="viridis")
        ax.set_ylabel(keys[1])
        fig.colorbar(im, ax=ax)
    fig.suptitle(f"{spec.path.name}: {table.num_rows} runs (blank: no value)", fontsize=10)
    fig.tight_layout()
    path = out / "plots.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return [path]


# -- command line --------------------------------------------------------------------------------
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("spec", type=Path, help="sweep spec (e.g. config/sweep_example.yaml)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="Dask scheduler of an existing cluster, e.g. tcp://host:8786 "
                   "(default: a LocalCluster of processes on this machine)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="LocalCluster worker processes (default: one per core); with "
                   "--scheduler, wait for N workers before submitting")
    p.add_argument("--out", type=Path, default=None,
                   help="output directory (default runs/sweep_<spec name>)")
    p.add_argument("--resume", action="store_true",
                   help="keep the runs already in --out's table, run the others")
    p.add_argument("--bags", default=None, metavar="all|N",
                   help="record bags: of every run, or of the N worst runs (default: none)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    if args.workers is not None and args.workers < 1:
        raise ConfigError("--workers", f"must be >= 1, got {args.workers}")
    spec = load_spec(args.spec)
    out = args.out if args.out is not None else Path("runs") / f"sweep_{args.spec.stem}"
    res = run_sweep(spec, out, scheduler=args.scheduler, workers=args.workers,
                    resume=args.resume, bags=args.bags, progress=not args.quiet)  # fmt: skip
    c = res.counts
    print(f"sweep: {res.total} runs ({res.skipped} already in the table, {res.ran} run): "
          f"{c['ok']} ok, {c['timeout']} timeout, {c['failed']} failed, {c['error']} errors, "
          f"{c['lost']} lost")
    print(f"table: {out / TABLE}  ({out / CSV})")
    if res.interrupted:
        print(f"flexjoint sweep: interrupted; {sum(c.values())} of {res.total} runs kept in "
              f"{out}: --resume continues", file=sys.stderr)
        return 130
    _print_ranking(res.summary)
    for p in res.plots:
        print(f"plot:  {p}")
    return 0 if c["lost"] == 0 else 1


def _print_ranking(summary: Path | None) -> None:
    if summary is None:
        return
    s = json.loads(summary.read_text())
    print(f"summary: {summary}  (ranked by {s['rank_by']}, lower is better)")
    for title in ("best", "worst"):
        for r in s[title]:
            fields = ", ".join(f"{k}={_fmt(v)}" for k, v in r.items() if k not in ("run",))
            print(f"  {title:5s} run {r['run']:4d}: {fields}")


def _fmt(v: Any) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)
