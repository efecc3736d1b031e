"""VRiseGuard (flexjoint_control/law/v_guard.py) on the V (6) of the headless paper run: quiet on
the run as it is (impacts, slides, detachments: 30 s, three rounds), and on a task that starts
far from the nominal; it fires within a second on a divergence grafted onto that run."""

from __future__ import annotations

import numpy as np
import pytest

from flexjoint_control.config import load_control_config
from flexjoint_control.headless.runner import load_run_config, simulate
from flexjoint_control.law.v_guard import VRiseGuard


@pytest.fixture(scope="module")
def V():
    res = simulate(load_run_config("config/paper.yaml"), 30.0)
    return res.t, res.V


def _first(guard: VRiseGuard, values) -> int | None:
    return next((k for k, v in enumerate(values) if guard.check(v)), None)


def test_quiet_on_the_paper_run_and_on_a_far_start(V):
    _, v = V
    limit = load_control_config("config/paper.yaml").control.V_rise_limit
    assert _first(VRiseGuard(limit), v) is None
    assert _first(VRiseGuard(limit), 20.0 * v) is None  # starts at V = 65: relative to it
    g = VRiseGuard(0.0)  # 0: no limit
    assert _first(g, np.r_[v, 1e9]) is None


def test_fires_on_a_divergence_and_resets_per_task(V):
    t, v = V
    grown = np.where(t > 20.0, v + np.expm1(5.0 * np.maximum(t - 20.0, 0.0)), v)
    g = VRiseGuard(50.0)
    k = _first(g, grown)
    assert k is not None and 20.0 < t[k] < 21.0, t[k] if k is not None else None
    g.reset()
    assert not g.check(1e3) and g.V_start == 1e3 and g.check(1e3 + 51.0)
    with pytest.raises(ValueError, match="V_rise_limit"):
        VRiseGuard(float("nan"))
