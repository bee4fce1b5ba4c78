"""The risk read off R, and the value / channelwise correctors."""

from __future__ import annotations

import numpy as np
import pytest

from percorr.contracts import BoundedErrorContract
from percorr.errors import ConfigError
from percorr.rng import make_rng
from percorr.runtime.invariant import load_invariant_set
from percorr.runtime.value import ValueCorrector, ValueRisk
from percorr.types import D_F, D_L, STATE_DIM, THETA, V_E, V_F, observation_from_state

R = load_invariant_set()
RISK = ValueRisk(R)


def _states(n: int, rng: np.random.Generator) -> np.ndarray:
    x = np.zeros((n, STATE_DIM))
    x[:, THETA] = rng.uniform(-0.3, 0.3, n)
    x[:, D_L] = rng.uniform(-1.7, 1.7, n)
    x[:, V_E] = rng.uniform(0.0, 24.0, n)
    x[:, V_F] = rng.uniform(0.0, 30.0, n)
    x[:, D_F] = rng.uniform(5.0, 120.0, n)
    return x


def test_value_risk_is_at_most_one_exactly_inside_r():
    x = _states(20_000, make_rng(0))
    lat, gap = R.margins(x)
    np.testing.assert_array_equal(RISK.lateral(x) <= 1.0, lat >= 0.0)
    np.testing.assert_array_equal(RISK.longitudinal(x) <= 1.0, gap >= 0.0)
    np.testing.assert_array_equal(RISK(x) <= 1.0, R.contains(x))
    assert 0.3 < R.contains(x).mean() < 0.9  # both sides are exercised


def test_longitudinal_share_is_required_over_actual_distance():
    x = np.zeros((3, STATE_DIM))
    x[:, V_E], x[:, V_F] = 20.0, 10.0
    need = R.vehicle_length + R.required_gap(x[:, V_E], x[:, V_F])
    x[:, D_F] = need[0] * np.array([1.0, 2.0, 0.5])
    np.testing.assert_allclose(RISK.longitudinal(x), [1.0, 0.5, 2.0])
    x[0, D_F] = 0.0
    assert RISK.longitudinal(x)[0] == np.inf


def _contract(err: tuple[float, float, float]) -> BoundedErrorContract:
    return BoundedErrorContract(
        ("theta", "d_L", "d_F"),
        (0, 1, 2),
        tuple(-e for e in err),
        err,
        n_samples=30,
        rng=make_rng(1),
    )


def _context(x: np.ndarray) -> np.ndarray:
    ctx = np.zeros_like(x)
    ctx[:, V_E], ctx[:, V_F] = x[:, V_E], x[:, V_F]
    return ctx


def test_channelwise_takes_the_riskiest_gap_and_the_laterally_riskiest_candidate():
    rng = make_rng(2)
    x = _states(400, rng)
    x = x[R.contains(x)][:200]
    y = observation_from_state(x)
    vc = ValueCorrector(_contract((0.05, 0.5, 6.0)), R, "channelwise")
    out = vc.correct(y, _context(x))
    pset = out.set
    assert pset is not None
    lo, hi = pset.lower, pset.upper
    xh = out.x_hat
    inside_box = (xh[:, [THETA, D_L, D_F]] >= lo - 1e-9) & (xh[:, [THETA, D_L, D_F]] <= hi + 1e-9)
    assert inside_box.all()
    ok = ~out.fallback
    assert ok.mean() > 0.9
    assert R.contains(xh[ok]).all()
    # the gap: the smallest d_F of the box inside R_long
    need = R.vehicle_length + R.required_gap(x[:, V_E], x[:, V_F])
    np.testing.assert_allclose(xh[ok, D_F], np.maximum(lo[ok, 2], need[ok]))
    # the lateral columns: no candidate inside R_lat is laterally riskier
    cand, valid = vc.candidate_states(pset, _context(x))
    j_lat = RISK.lateral(cand)
    best = np.where(valid & (j_lat <= 1.0), j_lat, -np.inf).max(axis=1)
    np.testing.assert_allclose(RISK.lateral(xh)[ok], best[ok])


def test_value_takes_one_candidate_of_largest_scalar_risk():
    rng = make_rng(3)
    x = _states(400, rng)
    x = x[R.contains(x)][:200]
    vc = ValueCorrector(_contract((0.05, 0.5, 6.0)), R, "value")
    out = vc.correct(observation_from_state(x), _context(x))
    assert out.set is not None
    cand, valid = vc.candidate_states(out.set, _context(x))
    j = RISK(cand)
    best = np.where(valid & (j <= 1.0), j, -np.inf).max(axis=1)
    ok = ~out.fallback
    np.testing.assert_allclose(out.risk[ok], best[ok])
    # one candidate: x_hat is a row of the candidates
    rows = np.arange(x.shape[0])
    np.testing.assert_array_equal(out.x_hat, cand[rows, out.index])


def test_a_set_outside_r_falls_back_and_is_flagged():
    x = np.zeros((1, STATE_DIM))
    x[0, V_E], x[0, V_F] = 20.0, 20.0
    y = np.array([[0.0, 1.65, 6.0]])  # near the lane edge, the lead almost touching
    for choice in ("value", "channelwise"):
        out = ValueCorrector(_contract((0.01, 0.02, 0.5)), R, choice).correct(y, _context(x))
        assert out.fallback.all()


def test_bad_arguments_are_config_errors():
    with pytest.raises(ConfigError):
        ValueCorrector(_contract((0.1, 0.1, 1.0)), R, "riskiest")  # type: ignore[arg-type]
    with pytest.raises(ConfigError):
        ValueCorrector(_contract((0.1, 0.1, 1.0)), R, grid=1)
