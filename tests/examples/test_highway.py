"""The second case study, small: percorr's contracts and runtime on highway-env's highway-v0."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("highway_env")

HERE = Path(__file__).resolve().parents[2] / "examples" / "highway"


@pytest.fixture(scope="module")
def hw():
    sys.path.insert(0, str(HERE))
    try:
        system = importlib.import_module("highway_system")
        study = importlib.import_module("highway_study")
    finally:
        sys.path.remove(str(HERE))
    return system, study


@pytest.fixture(scope="module")
def rset(hw):
    system, _ = hw
    return system.compute_invariant_set(d_step=0.1, theta_step=0.02, v_step=5.0)


@pytest.fixture(scope="module")
def env(hw):
    system, _ = hw
    return system.make_env(duration=6.0, vehicles=10)


@pytest.fixture(scope="module")
def fitted(hw, env):
    _, study = hw
    data = study.collect(env, 16, 6.0)
    return data, study.fit(data, 0, 4)


def test_the_invariant_set_is_the_systems_and_mostly_invariant(hw, rset) -> None:
    system, _ = hw
    assert rset.lane_width == 4.0 and rset.vehicle_length == 5.0
    assert rset.lateral_level < system.HALF_LANE
    check = system.check_invariance(rset, 2000, 1)
    assert check["lateral"] > 0.9 and check["longitudinal"] > 0.9
    # a state on the centre line at a safe gap is in R, one at the lane edge is not
    x = np.array([[0, 60, 25, 25, 0.0, 0.0, 60.0], [0, 60, 25, 25, 0.0, 1.9, 60.0]])
    np.testing.assert_array_equal(rset.contains(x), [True, False])


def test_perception_and_h_star(hw) -> None:
    system, _ = hw
    x = np.array([0.0, 30.0, 25.0, 20.0, 0.01, 0.3, 30.0])
    clear = system.Perception(system.Weather(0.0, 0.0), np.random.default_rng(0))
    y = np.array([clear.observe(x) for _ in range(200)])
    assert np.abs(y[:, 1] - 0.3).max() < 0.3 and np.abs(y[:, 2] - 30.0).max() < 3.0
    fog = system.Perception(system.Weather(1.0, 0.0), np.random.default_rng(0))
    far = x.copy()
    far[6] = 70.0  # beyond the 50 m a dense fog lets it see
    assert np.all([fog.observe(far)[2] == system.NO_LEAD for _ in range(20)])
    np.testing.assert_array_equal(system.perfect(far[None])[0], [0.01, 0.3, 70.0])
    far[6] = 150.0
    assert system.perfect(far[None])[0, 2] == system.NO_LEAD


def test_contract_fitted_on_logged_pairs_by_episode(fitted) -> None:
    data, fit = fitted
    assert data.groups is not None and data.n_groups == 16
    assert fit.parts.by == "groups"
    assert fit.estimator.column_quantiles is not None  # per-column inflation
    assert fit.estimator.transform.input_caps == (("y_d_F", 100.0),)


def test_every_method_runs_in_the_loop(hw, env, rset, fitted) -> None:
    _, study = hw
    _, fit = fitted
    contract = fit.estimator
    rt = study.correctors(contract, rset)
    eps = []
    for method in study.METHODS:
        ep, _ = study.run_episode(
            env, method, 5, contract=contract, runtime=rt.get(method), duration=6.0
        )
        ep.seed, ep.episode = 0, 0
        assert ep.steps >= 1 and 0 <= ep.covered <= ep.steps
        assert ep.safe == (not (ep.departed or ep.collided))
        assert 0 <= ep.monitor_fallback <= ep.steps and ep.fired <= ep.monitor_fallback
        if method != "monitored":  # only that method runs the consistency monitor
            assert ep.fired == ep.monitor_fallback == 0
        assert ep.collided_after_cut_in <= ep.collided
        eps.append(ep)
    # the same episode seed: the same traffic start and weather for every method
    assert len({(e.fog, e.rain) for e in eps}) == 1
    # a second episode per method, so the summary has pairs to test
    for method in study.METHODS:
        ep, _ = study.run_episode(
            env, method, 6, contract=contract, runtime=rt.get(method), duration=6.0
        )
        ep.seed, ep.episode = 0, 1
        eps.append(ep)
    summary = study.summarise(eps, 1)
    assert set(summary["methods"]) == set(study.METHODS)
    assert summary["paired"]["paper"]["pairs"] == 2


def test_on_policy_rounds_on_the_deployed_loop(hw, env, rset, fitted) -> None:
    _, study = hw
    from percorr.contracts import on_policy_rounds

    data, _ = fitted
    final, records = on_policy_rounds(
        data,
        lambda ds, r: study.fit(ds, 0, 2),
        study.deploy(env, rset, 1, 4.0, lambda m: None),
        1,
    )
    assert [r.round for r in records] == [1, 2]
    assert records[0].episodes == len(study.CORRECTORS)
    assert records[0].data_pairs == len(data) + records[0].pairs
    assert 0.0 <= records[-1].closed_loop.coverage <= 1.0
    assert final.column_quantiles is not None
