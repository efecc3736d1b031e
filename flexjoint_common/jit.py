"""Optional compilation of the plain-float kernels with numba (one source, two ways to run it).

The kernels (:mod:`flexjoint_sim.step_two_link`, :mod:`flexjoint_control.law.law_two_link`, the
closed-form jets of :mod:`flexjoint_common.model`) are written as module-level functions on floats,
tuples and small numpy arrays, a subset of Python that numba compiles. :func:`njit` compiles such
a function when numba is installed, and returns it unchanged otherwise: the same source runs
interpreted (no numba, or ``FLEXJOINT_JIT=0``) and compiled, and the tests check that both give
the same values. Compiled code is cached on disk (``cache=True``: next to the source, or in the
user's cache directory when that is read-only), so only the first process after an install pays
the compilation (``python -m flexjoint_common.jit`` does it ahead of time; ``make venv`` runs it).

numba keys a cached compilation on its own source file only: a kernel compiled into another one
(the plant step inside the compiled closed loop) would go on running the old code after an
edit or a ``git pull``, or fail on a changed signature. :func:`invalidate_stale_cache` therefore
keys the whole cache on the contents of every kernel source (:data:`KERNEL_SOURCES`) and drops
the project's cached compilations when any of them changed (at import, ~1 ms).

``FLEXJOINT_JIT``: ``auto`` (default: compile if numba imports), ``0`` (never), ``1`` (numba is
required: an ImportError otherwise).
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib
import os
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

__all__ = ["ENABLED", "KERNEL_SOURCES", "MODE", "invalidate_stale_cache", "njit", "warm_up"]

F = TypeVar("F", bound=Callable[..., Any])

MODE = os.environ.get("FLEXJOINT_JIT", "auto").strip().lower() or "auto"
if MODE not in ("auto", "0", "1"):
    raise ValueError(f"FLEXJOINT_JIT must be auto, 0 or 1, got {MODE!r}")


def _load_numba() -> Any:
    if MODE == "0":
        return None
    # numba reports compiled lines to coverage.py when that is importable (46 ms to import):
    # unless coverage is already running (then it is imported), it is not, for this process
    blocked = "coverage" not in sys.modules
    if blocked:
        sys.modules["coverage"] = None  # type: ignore[assignment]  # import -> ImportError
    try:
        import numba
    except ImportError:
        if MODE == "1":
            raise
        return None
    finally:
        if blocked and sys.modules.get("coverage", 0) is None:
            del sys.modules["coverage"]
    _skip_blas_probe()
    return numba


def _skip_blas_probe() -> None:
    """numba probes for scipy's BLAS when its array library loads (the first compilation or
    cache load): ``import scipy.linalg.cython_blas``, 0.2 s of a process's start-up. The kernels
    use no BLAS (2 × 2 algebra written out), so the probe is answered "absent" for this process
    (numba's ``np.dot`` & co. then stay unavailable in compiled code; scipy itself is not
    affected). Skipped when scipy.linalg is already loaded (the probe is then free)."""
    if "scipy.linalg" in sys.modules or "numba.np.arraymath" in sys.modules:
        return
    key = "scipy.linalg.cython_blas"
    sys.modules[key] = None  # type: ignore[assignment]  # import -> ImportError
    try:
        import numba.np.arraymath  # noqa: F401  # runs the probe
    finally:
        if sys.modules.get(key, 0) is None:
            del sys.modules[key]


#: Every source file holding compiled functions (relative to the repository / install root;
#: test_jit checks that it lists exactly the files that use :func:`njit`).
KERNEL_SOURCES = (
    "flexjoint_common/model.py",
    "flexjoint_control/headless/compiled_loop.py",
    "flexjoint_control/law/law_two_link.py",
    "flexjoint_control/task/blends.py",
    "flexjoint_control/task/geometry.py",
    "flexjoint_control/task/phase_machine.py",
    "flexjoint_control/task/plan.py",
    "flexjoint_control/task/segments.py",
    "flexjoint_sim/step_two_link.py",
)
ROOT = Path(__file__).resolve().parents[1]
_STAMP = "flexjoint_jit_sources.sha256"


def invalidate_stale_cache(root: Path = ROOT, sources: Sequence[str] = KERNEL_SOURCES) -> bool:
    """Drop numba's cached compilations (``*.nbi``, ``*.nbc`` next to ``sources``) when the
    contents of ``sources`` changed since they were cached; True if it dropped them. A cache
    that cannot be written (a read-only install) is left alone: numba then caches elsewhere,
    keyed on the installed files, which an install replaces all together."""
    digest = hashlib.sha256()
    for rel in sources:
        with contextlib.suppress(OSError):
            digest.update(rel.encode() + b"\0" + (root / rel).read_bytes())
    key = digest.hexdigest()
    stamp = root / sources[0]
    stamp = stamp.parent / "__pycache__" / _STAMP
    try:
        if stamp.read_text() == key:
            return False
    except OSError:
        pass
    try:
        for directory in {(root / rel).parent / "__pycache__" for rel in sources}:
            for cached in (*directory.glob("*.nbi"), *directory.glob("*.nbc")):
                cached.unlink(missing_ok=True)
        stamp.parent.mkdir(parents=True, exist_ok=True)
        tmp = stamp.with_name(f"{_STAMP}.{os.getpid()}")
        tmp.write_text(key)
        tmp.replace(stamp)
    except OSError:
        return False
    return True


_numba = _load_numba()
if _numba is not None:
    invalidate_stale_cache()
#: Whether :func:`njit` compiles (numba imported and not disabled).
ENABLED: bool = _numba is not None

#: Modules whose compiled functions :func:`warm_up` compiles (each has a ``_warm_up()``).
KERNEL_MODULES = (
    "flexjoint_common.model",
    "flexjoint_sim.step_two_link",
    "flexjoint_control.law.law_two_link",
    # a short closed loop: every kernel with its run-time types
    "flexjoint_control.headless.runner",
)


def njit(fn: F) -> F:
    """``numba.njit(cache=True)`` when enabled, else ``fn`` itself (``fn.py_func`` either way)."""
    if _numba is None:
        fn.py_func = fn  # type: ignore[attr-defined]
        return fn
    return _numba.njit(cache=True, nogil=True)(fn)  # type: ignore[no-any-return]


def warm_up(modules: tuple[str, ...] = KERNEL_MODULES) -> dict[str, float]:
    """Compile (or load from the cache) every kernel of ``modules``; seconds per module."""
    times = {}
    for name in modules:
        t0 = time.perf_counter()
        mod = importlib.import_module(name)
        hook = getattr(mod, "_warm_up", None)
        if hook is not None:
            hook()
        times[name] = time.perf_counter() - t0
    return times


if __name__ == "__main__":  # python -m flexjoint_common.jit: compile ahead of time
    if not ENABLED:
        print(f"flexjoint jit: disabled (FLEXJOINT_JIT={MODE}, numba "
              f"{'not installed' if MODE != '0' else 'not used'}); nothing to compile")
        sys.exit(0)
    for mod, sec in warm_up().items():
        print(f"flexjoint jit: {mod} ready in {sec:.2f} s")
