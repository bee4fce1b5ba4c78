"""The worked example: percorr's runtime on a lane keeper that is not percorr's world."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "lane_keeping.py"


@pytest.fixture(scope="module")
def lk():
    spec = importlib.util.spec_from_file_location("lane_keeping_example", EXAMPLE)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def fitted(lk):
    return lk.fit_contract(lk.log_pairs(40, 0), 0)


def test_the_systems_invariant_set_is_invariant_under_its_controller(lk) -> None:
    p = lk.LaneParams()
    rset = lk.EllipseInvariantSet(lk.lyapunov(p))
    assert lk.check_invariance(rset, p, 5000, 1) == 1.0
    # and it lies inside the lane
    d_max = np.sqrt(np.linalg.inv(rset.P)[0, 0])
    assert d_max < lk.HALF_LANE


def test_the_contract_fitted_on_the_systems_own_pairs_conforms(fitted) -> None:
    _, cov = fitted
    # held-out episodes, calibrated at 0.9: the interval must reach 0.9
    assert cov["ci_high"] >= 0.9 and cov["coverage"] >= 0.85


@pytest.mark.filterwarnings("ignore:.*different from the unwrapped version")
def test_the_corrected_loop_runs_through_the_gymnasium_wrapper(lk, fitted) -> None:
    contract, _ = fitted
    p = lk.LaneParams()
    env = lk.corrected_env(contract, p)
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=7)
    rset = lk.EllipseInvariantSet(lk.lyapunov(p))
    for _ in range(100):
        rec = info["correction"]
        if not rec["fallback"]:  # C_J's choice lies in the set and in R
            assert np.all(rec["x_hat"] >= rec["set_lower"]) and np.all(
                rec["x_hat"] <= rec["set_upper"]
            )
            assert rset.contains(rec["x_hat"][None])[0]
        np.testing.assert_array_equal(obs["y"], rec["x_hat"])  # the agent sees h*(x_hat)
        c = lk.controller(obs["y"].reshape(1, 2), p)
        obs, _, terminated, truncated, info = env.step(c)
        if terminated or truncated:
            break
    safe = lk.run_episodes(env, 5, 3, p)
    assert safe.shape == (5,)
