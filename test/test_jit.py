"""One source, two ways to run it: the numba-compiled kernels give the interpreted values.

flexjoint_common/jit.py compiles the plain-float kernels when numba is installed; with
``FLEXJOINT_JIT=0`` the same functions run in CPython. A closed-loop run covers every kernel on
every phase (plant, controller, references, phase logic); it must give the same bits both ways.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flexjoint_common import jit
from flexjoint_common.config import default_config_path
from flexjoint_control.headless.runner import load_run_config, simulate

#: One period of the paper's task (10 s) and the start of the next: every phase, and a
#: transition, a constrained phase and a detachment in round 2 with the steady controller.
DURATION = 12.0
FIELDS = ("t", "q", "dq", "theta", "dtheta", "U", "U_cmd", "V", "gap", "dgap", "lambda_",
          "lambda_d", "p_d", "p_nc", "phase")  # fmt: skip

_SCRIPT = """
import sys
import numpy as np
from flexjoint_common import jit
from flexjoint_control.headless.runner import load_run_config, simulate
assert not jit.ENABLED, "FLEXJOINT_JIT=0 must disable numba"
res = simulate(load_run_config(sys.argv[1]), float(sys.argv[2]))
np.savez(sys.argv[3], **{k: getattr(res, k) for k in sys.argv[4:]})
"""


def test_jit_mode_is_validated() -> None:
    env = {**os.environ, "FLEXJOINT_JIT": "maybe"}
    proc = subprocess.run([sys.executable, "-c", "import flexjoint_common.jit"], env=env,
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert proc.returncode != 0
    assert "FLEXJOINT_JIT must be auto, 0 or 1" in proc.stderr


def test_kernel_sources_are_every_file_with_compiled_functions() -> None:
    used = {p.relative_to(jit.ROOT).as_posix() for pkg in ("flexjoint_common", "flexjoint_bag",
            "flexjoint_sim", "flexjoint_control", "flexjoint_tools")
            for p in (jit.ROOT / pkg).rglob("*.py")
            if "njit" in p.read_text(encoding="utf-8") and p.name != "jit.py"}  # fmt: skip
    assert used == set(jit.KERNEL_SOURCES)


def test_a_changed_kernel_source_drops_every_cached_compilation(tmp_path: Path) -> None:
    """numba keys a cache on its own file: the plant step compiled into the closed loop must
    not outlive an edit of the plant (the stale loop ran the old step, or failed)."""
    sources = ("pkg/a.py", "pkg/sub/b.py")
    for rel in sources:
        (tmp_path / rel).parent.mkdir(parents=True)
        (tmp_path / rel).write_text("x = 1\n")
    caches = [tmp_path / "pkg/__pycache__/a.f-1.py311.nbi",
              tmp_path / "pkg/__pycache__/a.f-1.py311.1.nbc",
              tmp_path / "pkg/sub/__pycache__/b.g-3.py311.nbi"]  # fmt: skip
    other = tmp_path / "pkg/__pycache__/a.cpython-311.pyc"

    def fill() -> None:
        for c in (*caches, other):
            c.parent.mkdir(exist_ok=True)
            c.write_bytes(b"cache")

    fill()
    assert jit.invalidate_stale_cache(tmp_path, sources)  # no stamp yet: nothing known valid
    assert not any(c.exists() for c in caches) and other.exists()
    fill()
    assert not jit.invalidate_stale_cache(tmp_path, sources)  # unchanged sources: kept
    assert all(c.exists() for c in caches)
    (tmp_path / "pkg/sub/b.py").write_text("x = 2\n")  # the inner kernel edited
    assert jit.invalidate_stale_cache(tmp_path, sources)
    assert not any(c.exists() for c in caches) and other.exists()
    assert not jit.invalidate_stale_cache(tmp_path, sources)


@pytest.mark.skipif(not jit.ENABLED, reason="numba not enabled (FLEXJOINT_JIT=0 or missing)")
def test_closed_loop_run_is_bit_identical_compiled_and_interpreted(tmp_path: Path) -> None:
    cfg_path = str(default_config_path())
    out = tmp_path / "interpreted.npz"
    env = {**os.environ, "FLEXJOINT_JIT": "0"}
    subprocess.run([sys.executable, "-c", _SCRIPT, cfg_path, str(DURATION), str(out), *FIELDS],
                   env=env, check=True, timeout=300)  # fmt: skip
    compiled = simulate(load_run_config(cfg_path), DURATION)
    assert compiled.status == "ok"
    phases = set(compiled.phase.tolist())
    assert len(phases) == 5, phases  # free, approach, impact, constrained, detach
    with np.load(out) as interpreted:
        for key in FIELDS:
            a, b = getattr(compiled, key), interpreted[key]
            assert a.shape == b.shape, key
            same = (a == b) | (np.isnan(a) & np.isnan(b)) if a.dtype.kind == "f" else a == b
            assert same.all(), f"{key}: first difference at sample {np.argwhere(~same)[0]}"


@pytest.mark.skipif(not jit.ENABLED, reason="numba not enabled (FLEXJOINT_JIT=0 or missing)")
@pytest.mark.parametrize("law", ["flexible", "rigid"])
def test_compiled_loop_gives_the_interpreted_loop_bit_for_bit(law: str) -> None:
    """simulate's compiled samples (compiled_loop.run_samples) against its interpreted body,
    over a period with every phase: the same rows, events and counters."""
    cfg = load_run_config(default_config_path())
    fast = simulate(cfg, DURATION, law=law, compiled=True)
    slow = simulate(cfg, DURATION, law=law, compiled=False)
    assert fast.status == slow.status == "ok"
    for key in (*FIELDS, "tip"):
        a, b = getattr(fast, key), getattr(slow, key)
        assert np.array_equal(a, b), f"{law}: {key} differs"
    assert fast.counters == slow.counters
    assert fast.transitions == slow.transitions
    assert [(c.t_0, c.t_f, c.V_tau_0) for c in fast.cycles] == [
        (c.t_0, c.t_f, c.V_tau_0) for c in slow.cycles
    ]
