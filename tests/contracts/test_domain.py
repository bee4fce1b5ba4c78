"""The contract's input domain: D's range per column, kept in the contract file, and the
monitor's fallback while an observation lies outside it."""

from __future__ import annotations

import numpy as np
import pytest

from percorr.contracts import SampleSet, load_contract, make_estimator, save_contract
from percorr.contracts.domain import InputDomain
from percorr.errors import ConfigError
from percorr.rng import make_rng
from percorr.runtime.monitor import ConsistencyMonitor, MonitorConfig, MonitoredContract
from percorr.runtime.motion import ChassisTracker
from percorr.sim.vehicle import Chassis
from percorr.studies.synthetic import make_synthetic_dataset

NAMES = ("theta", "d_L", "d_F")


def test_range_with_margin_and_constant_columns_unchecked() -> None:
    y = np.array([[0.0, 5.0, 1.0], [10.0, 5.0, 3.0]])
    dom = InputDomain.from_data(y, ("a", "flag", "c"), margin=0.1)
    np.testing.assert_array_equal(dom.lower, [-1.0, -np.inf, 0.8])
    np.testing.assert_array_equal(dom.upper, [11.0, np.inf, 3.2])
    probe = np.array([[10.9, 99.0, 2.0], [11.1, 5.0, 2.0], [0.0, 5.0, 0.7], [5.0, -7.0, 3.2]])
    assert dom.outside(probe).tolist() == [False, True, True, False]
    back = InputDomain.from_dict(dom.to_dict())
    assert np.array_equal(back.lower, dom.lower) and back.names == dom.names


def test_bad_domains_and_observations_are_config_errors() -> None:
    with pytest.raises(ConfigError, match="finite"):
        InputDomain.from_data(np.array([[np.nan, 1.0]]), ("a", "b"))
    with pytest.raises(ConfigError, match=r"\(n, 2\)"):
        InputDomain.from_data(np.zeros((3, 3)), ("a", "b"))
    with pytest.raises(ConfigError, match="lower <= upper"):
        InputDomain(("a",), np.array([1.0]), np.array([0.0]))
    dom = InputDomain.from_data(np.array([[0.0, 1.0], [1.0, 2.0]]), ("a", "b"))
    with pytest.raises(ConfigError, match=r"\(B, 2\)"):
        dom.outside(np.zeros((2, 3)))
    with pytest.raises(ConfigError, match="malformed"):
        InputDomain.from_dict({"names": ["a"]})


def test_a_fitted_contract_keeps_its_training_range_in_the_file(tmp_path) -> None:
    ds = make_synthetic_dataset(600, make_rng(0)).select_state(NAMES)
    est = make_estimator("cqr", "fast", epochs=2)
    est.fit(ds.Y, ds.X, rng=make_rng(1), y_names=ds.y_names, x_names=ds.x_names)
    dom = est.input_domain
    assert dom is not None and dom.names == ds.y_names
    assert not dom.outside(ds.Y).any()
    est.conformalize(ds.Y, ds.X)
    save_contract(est, tmp_path / "c.pt")
    back = load_contract(tmp_path / "c.pt").input_domain
    assert back is not None and np.array_equal(back.upper, dom.upper)


class _Fixed:
    """A contract that always predicts one agreeing box (only the domain check can fire)."""

    x_names = NAMES
    y_names = ("y",)

    def predict_set(self, Y, *, calibrated=True):
        b = len(Y)
        lo = np.tile([-0.05, -0.3, 37.0], (b, 1))
        hi = np.tile([0.05, 0.3, 43.0], (b, 1))
        return SampleSet(np.repeat(((lo + hi) / 2)[:, None], 2, 1), lo, hi, NAMES, np.ones(3), 0.0)


def test_monitor_falls_back_while_outside_and_for_hold_after() -> None:
    """Kills: the domain check computed but not joined into the fallback mode."""
    dom = InputDomain(("y",), np.array([0.0]), np.array([1.0]))
    mon = ConsistencyMonitor(MonitorConfig(hold=0.25), ChassisTracker(Chassis()), domain=dom)
    used = MonitoredContract(_Fixed(), mon)
    ys = [0.5, 0.5, 2.0, 2.0, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5]
    outside, fallback = [], []
    for y in ys:
        mon.begin_step(np.array([10.0, 10.0]))
        used.predict_set(np.array([[y], [0.5]]))
        outside.append(bool(mon.outside[0]))
        fallback.append(bool(mon.fallback[0]))
        assert not mon.outside[1] and not mon.fallback[1] and not mon.fired.any()
        mon.end_step(np.zeros((2, 3)))
    assert outside == [y > 1.0 for y in ys]
    # hold 0.25 s = 5 steps of 0.05 s: the two outside steps and four after them
    assert fallback == [False, False, True, True, True, True, True, True, False, False, False]
    rows = np.array([1])
    mon.select(rows)
    assert mon.outside.shape == (1,)


def test_without_a_domain_the_monitor_is_unchanged() -> None:
    mon = ConsistencyMonitor(MonitorConfig(), ChassisTracker(Chassis()))
    used = MonitoredContract(_Fixed(), mon)
    mon.begin_step(np.array([10.0]))
    used.predict_set(np.array([[99.0]]))
    assert not mon.outside.any() and not mon.fallback.any()
