import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from percorr.contracts import SampleSet
from percorr.errors import ConfigError
from percorr.runtime.corrector import RuntimeCorrector, correct
from percorr.runtime.invariant import BoxInvariantSet
from percorr.runtime.risk import RiskFunction
from percorr.types import D_F, D_L, THETA

J = RiskFunction.paper()
W = 4.79
L = 3.5


def _state(theta=0.0, d_l=0.0, d_f=50.0):
    x = np.zeros(7)
    x[THETA], x[D_L], x[D_F] = theta, d_l, d_f
    return x


def test_paper_risk_closed_form():
    # terms: 0.2 / (pi/2 - |theta|), 0.4 / (L/2 - |d_L|), 0.4 / (d_F - W); max wins
    assert J(_state(0.0, 0.0, 50.0)) == pytest.approx(0.4 / 1.75)
    assert J(_state(0.0, 0.0, 6.0)) == pytest.approx(0.4 / (6.0 - W))
    assert J(_state(1.2, 0.0, 50.0)) == pytest.approx(0.2 / (math.pi / 2 - 1.2))
    # the nearer side counts: d_L = -1.5 is 0.25 m from the right edge
    assert J(_state(0.0, -1.5, 50.0)) == pytest.approx(0.4 / 0.25)
    assert J(_state(0.0, -1.5, 50.0)) == J(_state(0.0, 1.5, 50.0))
    # on or past a boundary: infinite risk
    assert J(_state(0.0, 1.75, 50.0)) == math.inf
    assert J(_state(0.0, 0.0, 4.0)) == math.inf
    # stations and speeds carry no weight
    x = _state()
    x[:4] = [1e4, -3.0, 99.0, -7.0]
    assert J(x) == J(_state())


def test_risk_config_checks():
    with pytest.raises(ConfigError, match=">= 0"):
        RiskFunction((-1.0,), (0.0,), (1.0,))
    with pytest.raises(ConfigError, match="below"):
        RiskFunction((1.0,), (1.0,), (1.0,))
    with pytest.raises(ConfigError, match="7 weights"):
        RiskFunction.paper(weights=(1.0,))


safe_states = st.tuples(st.floats(-1.5, 1.5), st.floats(-1.7, 1.7), st.floats(4.8, 200.0)).map(
    lambda t: _state(*t)
)


@settings(max_examples=200, deadline=None)
@given(safe_states, st.floats(0.0, 1.0), st.integers(0, 2))
def test_risk_grows_towards_the_unsafe_boundary(x, frac, which):
    """Moving one weighted coordinate part of the way to its nearest boundary never lowers J."""
    col = (THETA, D_L, D_F)[which]
    y = x.copy()
    if col == D_F:
        y[col] = x[col] - frac * (x[col] - W)
    else:
        edge = (math.pi / 2 if col == THETA else L / 2) * np.sign(x[col] or 1.0)
        y[col] = x[col] + frac * (edge - x[col])
    assert J(y) >= J(x) >= 0.0


@settings(max_examples=200, deadline=None)
@given(safe_states)
def test_risk_is_symmetric_in_heading_and_offset(x):
    y = x.copy()
    y[THETA], y[D_L] = -x[THETA], -x[D_L]
    assert J(y) == J(x)


@settings(max_examples=100, deadline=None)
@given(
    st.tuples(st.floats(-1.4, 1.4), st.floats(-1.6, 1.6), st.floats(5.0, 100.0)),
    st.tuples(st.floats(0.0, 0.1), st.floats(0.0, 0.1), st.floats(0.0, 20.0)),
    arrays(np.float64, (64, 3), elements=st.floats(0.0, 1.0)),
)
def test_riskiest_point_maximises_risk_over_the_box(lo3, width3, u):
    lo = _state(*lo3)
    hi = lo.copy()
    hi[[THETA, D_L, D_F]] += width3
    corner = J.riskiest_point(lo[None], hi[None])[0]
    assert np.all(corner >= lo) and np.all(corner <= hi)
    # at most one column leaves the box centre
    assert np.sum(~np.isclose(corner, 0.5 * (lo + hi))) <= 1
    pts = np.tile(lo, (64, 1))
    pts[:, [THETA, D_L, D_F]] = lo[[THETA, D_L, D_F]] + u * np.asarray(width3)
    assert J(corner) >= J(pts).max()


R = BoxInvariantSet([-np.inf] * 4 + [-0.5, -1.5, 8.0], [np.inf] * 4 + [0.5, 1.5, np.inf])


@settings(max_examples=150, deadline=None)
@given(
    arrays(np.float64, (3, 12, 3), elements=st.floats(-2.0, 2.0)),
    arrays(np.float64, (3, 12), elements=st.floats(0.0, 60.0)),
)
def test_corrector_equals_brute_force(small, gaps):
    cand = np.zeros((3, 12, 7))
    cand[..., THETA] = small[..., 0] * 0.4
    cand[..., D_L] = small[..., 1]
    cand[..., D_F] = gaps
    out = correct(cand, R, J)
    for b in range(3):
        inside = [i for i in range(12) if R.contains(cand[b, i][None])[0]]
        if inside:
            best = max(inside, key=lambda i: (J(cand[b, i]), -i))
            assert not out.fallback[b]
            assert out.index[b] == best
            assert out.n_inside[b] == len(inside)
        else:
            assert out.fallback[b]
            assert out.index[b] == int(np.argmax(J(cand[b])))
        np.testing.assert_array_equal(out.x_hat[b], cand[b, out.index[b]])
        assert out.risk[b] == J(cand[b, out.index[b]])
    # batched equals row by row, and the order of candidates does not change the chosen risk
    for b in range(3):
        single = correct(cand[b : b + 1], R, J)
        assert single.index[0] == out.index[b]
        perm = correct(cand[b : b + 1, ::-1], R, J)
        assert perm.risk[0] == out.risk[b]


def test_fallback_is_flagged_and_can_pass_the_observation_through():
    class Fixed:
        x_names = ("theta", "d_L", "d_F")

        def predict_set(self, Y, *, calibrated=True):
            s = np.zeros((1, 2, 3))
            s[0, :, 2] = [5.0, 6.0]  # both gaps below R's 8 m
            return SampleSet(s, s.min(1), s.max(1), self.x_names, np.ones(3))

    y = np.array([[0.0, 0.0, 5.5]])
    ctx = np.zeros((1, 7))
    res = RuntimeCorrector(Fixed(), R).correct(y, ctx)
    assert res.fallback[0] and res.n_inside[0] == 0
    assert res.y_hat[0, 2] == 5.0  # riskiest candidate: the smallest gap
    passthrough = RuntimeCorrector(Fixed(), R, fallback="observation").correct(y, ctx)
    np.testing.assert_array_equal(passthrough.y_hat, y)


def test_fallback_never_returns_a_candidate_the_set_excludes():
    """With no candidate inside R, the riskiest *valid* candidate is chosen, not any candidate."""
    cand = np.zeros((2, 3, 7))
    cand[:, :, 6] = [[4.0, 6.0, 7.0], [5.0, 6.0, 7.0]]  # all gaps below R's 8 m: fallback
    valid = np.array([[False, True, True], [False, False, False]])
    res = correct(cand, R, RiskFunction.paper(), valid=valid)
    assert res.fallback.all()
    assert res.index[0] == 1  # 4 m is riskier but lies outside the (shrunk) set
    assert res.index[1] == 0  # a row with no valid candidate still gets the riskiest one


def test_hull_corner_makes_the_box_case_exact():
    """With a box R, the corrector attains max J over hull ∩ R even when no sample reaches it."""

    class Box:
        x_names = ("theta", "d_L", "d_F")

        def predict_set(self, Y, *, calibrated=True):
            lo = np.array([[-0.1, -0.2, 6.0]])
            hi = np.array([[0.05, 0.3, 20.0]])
            s = np.array([[[0.0, 0.0, 15.0], [0.01, 0.1, 18.0]]])
            return SampleSet(s, lo, hi, self.x_names, np.ones(3))

    ctx = np.zeros((1, 7))
    hull = RuntimeCorrector(Box(), R).correct(np.zeros((1, 3)), ctx)
    # hull ∩ R: theta [-0.1, 0.05], d_L [-0.2, 0.3], d_F [8, 20]; the end terms are
    # 0.2 / (pi/2 - 0.1) = 0.136, 0.4 / (1.75 - 0.3) = 0.276, 0.4 / (8 - W) = 0.125, so only d_L
    # moves to its end and the other columns take the samples' median (0.005 rad, 16.5 m)
    np.testing.assert_allclose(hull.x_hat[0, [THETA, D_L, D_F]], [0.005, 0.3, 16.5])
    assert hull.risk[0] == pytest.approx(0.4 / 1.45)
    samples_only = RuntimeCorrector(Box(), R, candidates="samples").correct(np.zeros((1, 3)), ctx)
    # samples only: the second sample is riskier (d_L = 0.1 m: 0.4 / 1.65 > 0.4 / 1.75)
    assert samples_only.index[0] == 1 and samples_only.x_hat[0, D_F] == 18.0


def test_an_opened_gap_side_does_not_turn_the_hull_point_into_no_lead():
    """A d_F side opened to 1000 m ("possibly out of view") must not put the hull point's gap
    at the box midpoint (~500 m, which h* reports as no lead) while the samples see a lead."""

    class Opened:
        x_names = ("theta", "d_L", "d_F")

        def predict_set(self, Y, *, calibrated=True):
            lo = np.array([[-0.05, -0.8, 20.0]])
            hi = np.array([[0.05, 0.8, 1000.0]])
            s = np.array([[[0.0, 0.1, 30.0], [0.0, -0.1, 40.0], [0.01, 0.0, 50.0]]])
            return SampleSet(s, lo, hi, self.x_names, np.ones(3))

    res = RuntimeCorrector(Opened(), R).correct(np.zeros((1, 3)), np.zeros((1, 7)))
    assert res.index[0] == 3  # the hull point: d_L at its end
    assert abs(res.x_hat[0, D_L]) == pytest.approx(0.8)
    assert res.x_hat[0, D_F] == pytest.approx(40.0)  # the samples' median, a lead in view
    assert res.y_hat[0, 2] == pytest.approx(40.0)
    point = RiskFunction.paper().riskiest_point(np.zeros((1, 7)), np.ones((1, 7)))
    assert point[0, THETA] == 0.5  # without a centre, the box midpoint as before


def test_runtime_uses_context_for_uncovered_columns():
    class GapOnly:
        x_names = ("d_F",)

        def predict_set(self, Y, *, calibrated=True):
            s = Y[:, None, 2:3] + np.array([[-1.0], [0.0], [1.0]])
            return SampleSet(s, s.min(1), s.max(1), self.x_names, np.ones(1))

    ctx = np.array([_state(0.2, -0.4, 999.0)])
    ctx[0, 2] = 17.0  # ego speed from odometry
    corr = RuntimeCorrector(GapOnly(), R)
    res = corr.correct(np.array([[0.3, 0.1, 30.0]]), ctx)
    assert res.x_hat[0, 2] == 17.0 and res.x_hat[0, THETA] == 0.2 and res.x_hat[0, D_F] == 29.0
    np.testing.assert_allclose(res.y_hat, [[0.2, -0.4, 29.0]])
    with pytest.raises(ConfigError, match="context"):
        corr.correct(np.array([[0.3, 0.1, 30.0]]))
