"""The corrector where its other tests leave it open: each build-time check's one-line error
(type and full message: what to pass), the documented defaults (``calibrated=True``, the
system's own ``h*``, one box point for an ``R`` that is not a box), contract columns that are
not a run ending at the last state column, a context given in integers, a shrunk hull (samples
outside it and its box points dropped), the fallback pool of a row whose set has no candidate,
and what :meth:`RuntimeCorrector.correct_set` and ``__call__`` return.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from percorr.contracts import SampleSet
from percorr.errors import ConfigError
from percorr.runtime.corrector import (
    RuntimeCorrector,
    check_context,
    check_observe,
    check_risk,
    correct,
    sample_median,
)
from percorr.runtime.invariant import BoxInvariantSet
from percorr.runtime.risk import RiskFunction
from percorr.runtime.system import SystemSpec
from percorr.types import D_F, D_L, STATE_NAMES, THETA, observation_from_state

W = 4.79  # the ACC car length: J's gap term is 0.4 / (d_F - W)
NAMES = ("theta", "d_L", "d_F")
ALL = ", ".join(STATE_NAMES)
INF = np.inf
R = BoxInvariantSet([-INF] * 4 + [-0.5, -1.5, 8.0], [INF] * 4 + [0.5, 1.5, INF])
R_NEAR = BoxInvariantSet([-INF] * 6 + [5.0], [INF] * 7)  # only d_F >= 5 m


def _exact(message: str) -> str:
    """A ``match=`` pattern for exactly ``message``."""
    return "^" + re.escape(message) + "$"


class Fixed:
    """A contract answering one given set, recording what it was asked."""

    def __init__(self, pset: SampleSet) -> None:
        self.pset = pset
        self.x_names = pset.names
        self.calls: list[tuple[np.ndarray, object]] = []

    def predict_set(self, Y: Any, *, calibrated: object = "not passed") -> SampleSet:
        self.calls.append((Y, calibrated))
        return self.pset


def _set(samples: Any, names: tuple[str, ...] = NAMES, quantile: float = 0.0) -> SampleSet:
    s = np.asarray(samples, dtype=np.float64)
    return SampleSet(s, s.min(axis=1), s.max(axis=1), names, np.ones(len(names)), quantile)


def _gaps(*rows: list[float]) -> SampleSet:
    """Sets over ``d_F`` only, one row of sampled gaps per observation."""
    return _set(np.asarray(rows, dtype=np.float64)[..., None], ("d_F",))


# -- the build-time checks: a ConfigError whose one line says what to pass --------------------


def _risk_raises(x: np.ndarray) -> np.ndarray:
    raise ValueError("boom")


@pytest.mark.parametrize(
    ("risk", "message"),
    [
        (
            RiskFunction((1.0,), (0.0,), (1.0,)),
            f"the risk function reads 1 columns, the state has 7 ({ALL}): build J over the full "
            "state, e.g. RiskFunction.paper(system=SystemSpec(...)) for your layout",
        ),
        (3, "the risk function int is not callable"),
        (
            _risk_raises,
            f"the risk function fails on (B, M, 7) states ({ALL}): ValueError: boom",
        ),
        (
            lambda x: np.zeros(1),
            "the risk function must map (B, M, S) states to (B, M) values, got shape (1,) for "
            "(1, 2, 7)",
        ),
    ],
    ids=["dim", "not-callable", "fails", "shape"],
)
def test_check_risk_says_what_is_wrong(risk: object, message: str) -> None:
    """Fails if a message of check_risk loses its text, its column list or the type named
    (the string, join and ``type(None)`` mutants), or is dropped (``ConfigError(None)``)."""
    with pytest.raises(ConfigError, match=_exact(message)):
        check_risk(risk, STATE_NAMES)


def test_check_risk_accepts_a_plain_function_without_dim() -> None:
    """A ``dim`` attribute is optional: fails if ``getattr(risk, "dim")`` loses its default."""
    check_risk(lambda x: np.asarray(x)[..., D_F], STATE_NAMES)  # no error
    gap: Any = lambda x: -np.asarray(x)[..., D_F]  # noqa: E731
    corr = RuntimeCorrector(Fixed(_gaps([20.0, 9.0])), R, gap, candidates="samples")
    assert corr.correct(np.zeros((1, 3)), np.zeros((1, 7))).index[0] == 1


def _observe_raises(x: np.ndarray) -> np.ndarray:
    raise IndexError("no column 6")


HINT = (
    ". The default h* is percorr's ACC observer over 7 columns; pass observe= for your layout "
    "(e.g. SystemSpec(...).observe, or a function picking the columns your controller reads)"
)


@pytest.mark.parametrize(
    ("observe", "message"),
    [
        (
            _observe_raises,
            f"observe= (h*) fails on (B, 7) states of the columns ({ALL}): IndexError: no "
            f"column 6{HINT}",
        ),
        (
            lambda x: [["a", "b"], ["c", "d"]],
            f"observe= (h*) fails on (B, 7) states of the columns ({ALL}): ValueError: could "
            f"not convert string to float: 'a'{HINT}",
        ),
        (
            lambda x: np.zeros(2),
            "observe= (h*) must map (B, S) states to (B, dy) observations, got shape (2,) for "
            "B = 2",
        ),
    ],
    ids=["fails", "not-numbers", "shape"],
)
def test_check_observe_says_what_is_wrong(
    observe: Callable[[np.ndarray], np.ndarray], message: str
) -> None:
    """Fails if the message loses text or names the wrong type, or if observations that are
    not numbers pass the check (``dtype=np.float64`` dropped)."""
    with pytest.raises(ConfigError, match=_exact(message)):
        check_observe(observe, STATE_NAMES)
    assert check_observe(observation_from_state, STATE_NAMES) == 3


def test_check_context_says_what_to_pass() -> None:
    """Fails if a message of check_context loses text, or miscounts the rows (``rows = None``,
    ``any(axis=None)``); a NaN in a column the contract predicts is no error."""
    needed = [0, 1, 2, 3, 4, 5]
    with pytest.raises(
        ConfigError,
        match=_exact(
            "the contract covers only ['d_F']; pass context= (B, 7) states for the other "
            "columns ['p_E', 'p_F', 'v_E', 'v_F', 'theta', 'd_L'] (what the car knows: "
            "odometry, its own estimates; never the true state)"
        ),
    ):
        check_context(None, 3, STATE_NAMES, needed, ("d_F",))
    with pytest.raises(
        ConfigError,
        match=_exact(
            f"context must have shape (3, 7) (one row per observation, one column per state "
            f"column {list(STATE_NAMES)}), got (3, 6)"
        ),
    ):
        check_context(np.zeros((3, 6)), 3, STATE_NAMES, needed, ("d_F",))
    ctx = np.zeros((3, 7))
    ctx[0, THETA] = np.nan
    ctx[1, D_F] = np.nan  # predicted by the contract: not read
    ctx[2, 2] = np.inf  # v_E
    with pytest.raises(
        ConfigError,
        match=_exact(
            "context holds NaN or infinity in the column(s) ['theta', 'v_E'] (2 row(s)); R and "
            "J read every state column the contract does not predict, so each such row would "
            "fall back: pass the car's own value there (or any finite value for a column R and "
            "J ignore)"
        ),
    ):
        check_context(ctx, 3, STATE_NAMES, needed, ("d_F",))
    ctx[[0, 2]] = 0.0
    np.testing.assert_array_equal(check_context(ctx, 3, STATE_NAMES, needed, ("d_F",)), ctx)


def test_an_integer_context_is_read_as_floats() -> None:
    """Fails if the context keeps an integer dtype (``dtype=np.float64`` dropped): the box
    points would then be rounded to whole metres (a 5 m gap at 5.5 m, riskier than the set)."""
    ints: Any = [[0, 0, 0, 0, 0, 0, 0]]  # a list of integers, as a user may pass
    assert check_context(ints, 1, STATE_NAMES, [0], ("d_F",)).dtype == np.float64
    corr = RuntimeCorrector(Fixed(_gaps([5.5, 6.5, 7.5])), R_NEAR)
    ctx_int: Any = np.zeros((1, 7), dtype=np.int64)
    res = corr.correct(np.zeros((1, 3)), ctx_int)
    # the box point's gap is the set's smallest, 5.5 m: tied with sample 0, which wins the tie
    assert res.index[0] == 0
    assert res.x_hat[0, D_F] == 5.5
    assert res.risk[0] == pytest.approx(0.4 / (5.5 - W))


class _ThreeColumns:
    x_names = NAMES


class _Yaw:
    x_names = ("theta", "yaw")


@pytest.mark.parametrize(
    ("contract", "kwargs", "message"),
    [
        (
            _ThreeColumns(),
            {"state_names": NAMES},
            "the state ['theta', 'd_L', 'd_F'] is not percorr's ACC layout, so the ACC defaults "
            "do not apply: pass risk= and observe= (or system=SystemSpec(...) naming your "
            "layout and constants)",
        ),
        (
            _Yaw(),
            {},
            f"contract columns ['yaw'] are not state columns {list(STATE_NAMES)} (pass "
            "state_names= naming the full state)",
        ),
        (
            _ThreeColumns(),
            {"system": "acc", "state_names": NAMES, "observe": lambda x: x},
            "no default risk for the state ['theta', 'd_L', 'd_F']: pass risk= (e.g. "
            "RiskFunction.paper(system=SystemSpec(state_names=...)))",
        ),
        (
            _ThreeColumns(),
            {"candidates": "box"},
            "candidates must be 'hull' or 'samples', got 'box'",
        ),
        (
            _ThreeColumns(),
            {"risk": lambda x: np.asarray(x)[..., D_F]},
            "candidates='hull' needs a risk with riskiest_point() (a RiskFunction); function "
            "has none: pass candidates='samples'",
        ),
        (
            _ThreeColumns(),
            {"fallback": "hold"},
            "fallback must be 'riskiest' or 'observation', got 'hold'",
        ),
    ],
    ids=["not-acc", "columns", "no-risk", "candidates", "hull-risk", "fallback"],
)
def test_the_corrector_says_what_to_pass(
    contract: Any, kwargs: dict[str, Any], message: str
) -> None:
    """Fails if a build-time message loses text, names ``None`` instead of the layout or the
    risk's type, is dropped, or if the missing-columns check is skipped (``missing = None``,
    which then fails with a bare ``ValueError`` from ``index``)."""
    with pytest.raises(ConfigError, match=_exact(message)):
        RuntimeCorrector(contract, R, **kwargs)


# -- the documented defaults ------------------------------------------------------------------


def test_calibrated_defaults_to_true_and_reaches_the_contract_with_float_observations() -> None:
    """Fails if ``calibrated`` defaults to False, is stored or passed as ``None`` or not passed
    at all, or if ``correct`` hands the contract integers (``predict_set`` takes ``(B, dy)
    float64``)."""
    contract = Fixed(_gaps([20.0, 30.0]))
    ctx = np.zeros((1, 7))
    ints: Any = [[0, 0, 25]]
    RuntimeCorrector(contract, R).correct(ints, ctx)
    RuntimeCorrector(contract, R, calibrated=False).correct(ints, ctx)
    (y_default, cal_default), (_, cal_off) = contract.calls
    assert cal_default is True and cal_off is False
    assert isinstance(y_default, np.ndarray) and y_default.dtype == np.float64


def test_a_system_with_its_own_layout_gets_its_own_observer() -> None:
    """Without ``observe=``, ``h*`` is the system's (fails if the ACC observer is taken for
    every system: it cannot read a 3-column state)."""
    spec = SystemSpec("lateral", state_names=NAMES, observation=("d_L", "d_F"))
    box = BoxInvariantSet([-0.5, -1.5, 8.0], [0.5, 1.5, INF])
    corr = RuntimeCorrector(Fixed(_set([[[0.0, 0.2, 150.0]]])), box, system=spec)
    res = corr.correct(np.zeros((1, 2)))
    np.testing.assert_array_equal(res.y_hat, [[0.2, spec.no_lead_distance]])


class HalfSpace:
    """``R = {d_F >= 5}``, not a :class:`BoxInvariantSet`."""

    def contains(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(np.asarray(x)[:, D_F] >= 5.0)


def test_an_invariant_set_that_is_not_a_box_adds_one_box_point() -> None:
    """With a non-box R the hull candidates are the N samples and the box's riskiest point,
    nothing more (fails if a second, box ∩ R point is made or its slot left to the context)."""
    pset = _gaps([6.0, 20.0, 30.0])
    pset = SampleSet(pset.samples, np.array([[5.5]]), pset.upper, pset.names, pset.scale)
    corr = RuntimeCorrector(Fixed(pset), HalfSpace())
    ctx = np.zeros((1, 7))
    ctx[0, D_F] = 5.2  # not read (the contract predicts d_F), but inside R and riskier
    cand = corr.candidate_states(pset, ctx)
    assert cand.shape == (1, 4, 7)
    assert cand[0, 3, D_F] == 5.5
    res = corr.correct(np.zeros((1, 3)), ctx)
    assert res.index[0] == 3 and res.x_hat[0, D_F] == 5.5


@pytest.mark.parametrize(
    ("names", "samples", "best"),
    [
        (("theta", "d_F"), [[0.0, 30.0], [0.1, 6.0], [0.0, 50.0]], 1),
        (("theta", "d_L"), [[0.0, 0.0], [0.1, 1.0], [0.0, -0.5]], 1),
        (("p_E", "v_E", "d_F"), [[1.0, 9.0, 40.0], [2.0, 8.0, 30.0], [3.0, 7.0, 6.0]], 2),
    ],
    ids=["gap-apart", "run-not-last", "scattered"],
)
def test_contract_columns_anywhere_in_the_state(
    names: tuple[str, ...], samples: list[list[float]], best: int
) -> None:
    """The chosen sample lands in the contract's own columns, the context fills the others;
    fails if columns that are not one run are indexed as a run (``run`` inverted or forced,
    ``asarray(None)``) or a run not ending at the last column is cut as ``cols[0]:``."""
    ctx = np.array([[10.0, 60.0, 12.0, 13.0, 0.05, 0.0, 45.0]])
    corr = RuntimeCorrector(Fixed(_set([samples], names)), R_NEAR, candidates="samples")
    res = corr.correct(np.zeros((1, 3)), ctx)
    expect = ctx[0].copy()
    expect[[STATE_NAMES.index(c) for c in names]] = samples[best]
    assert res.index[0] == best
    np.testing.assert_array_equal(res.x_hat[0], expect)


# -- a shrunk hull, the fallback pool ---------------------------------------------------------


def test_a_shrunk_hull_drops_the_samples_outside_it() -> None:
    """With ``quantile < 0`` a sample outside the shrunk box is no candidate, the box points
    are (a box of zero width in a column is not empty); ties go to the sample. Fails if the
    mask is dropped, not passed or passed as the fallback, if it loses its sample part or its
    box part, or if ``<=`` becomes ``<`` (the mask mutants that raise fail too)."""
    lo = np.array([[0.0, -0.2, 20.0], [-0.05, -0.1, 20.0]])
    hi = np.array([[0.0, 0.2, 30.0], [0.05, 0.3, 30.0]])
    samples = np.array(
        [
            [[0.0, 0.0, 25.0], [0.0, 1.0, 25.0], [0.0, 0.1, 22.0]],  # 1: outside, riskiest
            [[0.0, 0.3, 25.0], [0.0, 0.0, 25.0], [0.0, 1.2, 25.0]],  # 2: outside, riskiest
        ]
    )
    pset = SampleSet(samples, lo, hi, NAMES, np.ones(3), -0.5, True)
    corr = RuntimeCorrector(Fixed(pset), R)
    res = corr.choose(pset, np.zeros((2, 7)))
    # row 0: the box point moves d_L to its end (-0.2, the first of two equally near ends);
    # row 1: the box point (d_L = 0.3) ties with sample 0, which is at that end already
    np.testing.assert_array_equal(res.index, [3, 0])
    np.testing.assert_allclose(res.x_hat[0, [THETA, D_L, D_F]], [0.0, -0.2, 25.0])
    np.testing.assert_allclose(res.risk, [0.4 / 1.55, 0.4 / 1.45])
    np.testing.assert_array_equal(res.n_inside, [4, 4])
    assert not res.fallback.any()
    out = corr.correct_set(pset, np.zeros((2, 3)), np.zeros((2, 7)))
    np.testing.assert_array_equal(out.index, [3, 0])


def test_a_row_whose_set_has_no_candidate_falls_back_to_the_riskiest_of_all() -> None:
    """Fails if the pool of such a row is not all candidates (``None``/``False`` instead of
    ``True``, or ``any`` over the whole batch, which a row with valid candidates then hides):
    the riskiest, 4 m, is the last candidate, not the first."""
    cand = np.zeros((2, 3, 7))
    cand[:, :, D_F] = [[6.0, 4.0, 7.0], [7.0, 6.0, 4.0]]  # every gap below R's 8 m
    valid = np.array([[True, False, True], [False, False, False]])
    res = correct(cand, R, RiskFunction.paper(), valid=valid)
    assert res.fallback.all()
    np.testing.assert_array_equal(res.index, [0, 2])
    np.testing.assert_array_equal(res.x_hat[:, D_F], [6.0, 4.0])


# -- what correct_set and __call__ return -----------------------------------------------------


def test_correct_set_returns_the_set_and_float_observations_row_by_row() -> None:
    """``set`` is the set passed (fails if dropped); ``y_hat`` is float64 even from an observer
    answering float32 (fails if ``dtype=np.float64`` is dropped); with ``"observation"`` only
    the rows that fall back pass ``y`` through, the others keep ``h*(x_hat)`` (fails if they
    get ``None``)."""
    pset = _gaps([5.0, 6.0], [20.0, 30.0])  # row 0: both gaps below 8 m, falls back
    y = np.array([[0.1, 0.2, 5.5, 9.0], [0.0, 0.0, 25.0, 9.0]])  # a 4th (filter) column
    ctx = np.zeros((2, 7))
    res = RuntimeCorrector(Fixed(pset), R, fallback="observation").correct_set(pset, y, ctx)
    assert res.set is pset
    np.testing.assert_array_equal(res.fallback, [True, False])
    np.testing.assert_array_equal(res.y_hat, [[0.1, 0.2, 5.5], [0.0, 0.0, 20.0]])

    def observe32(x: np.ndarray) -> np.ndarray:
        return observation_from_state(x).astype(np.float32)

    corr = RuntimeCorrector(Fixed(pset), R, observe=observe32)
    out = corr.correct_set(pset, y, ctx)
    assert out.y_hat is not None and out.y_hat.dtype == np.float64
    np.testing.assert_array_equal(out.y_hat, [[0.0, 0.0, 5.0], [0.0, 0.0, 20.0]])


def test_calling_the_corrector_returns_the_corrected_observations() -> None:
    """``corrector(y, context)`` is ``corrector.correct(y, context).y_hat`` (fails if ``y`` or
    the context is not passed on, or the result is dropped)."""

    class Shifted:
        x_names: tuple[str, ...] = ("d_F",)

        def predict_set(self, Y: Any, *, calibrated: bool = True) -> SampleSet:
            return _set(np.asarray(Y)[:, None, 2:3] + np.array([[-1.0], [1.0]]), ("d_F",))

    corr = RuntimeCorrector(Shifted(), R)
    y = np.array([[0.0, 0.0, 30.0], [0.0, 0.0, 50.0]])
    ctx = np.zeros((2, 7))
    ctx[:, D_L] = [0.1, -0.2]
    out = corr(y, ctx)
    np.testing.assert_array_equal(out, corr.correct(y, ctx).y_hat)
    np.testing.assert_allclose(out, [[0.0, 0.1, 29.0], [0.0, -0.2, 49.0]])


@pytest.mark.parametrize("n", [1, 2, 3, 100, 101])
def test_sample_median_is_numpys_median_to_the_bit(n: int) -> None:
    """The candidates' centre: odd and even sample counts, ties, an infinity, negative zeros
    (the middle values all -0.0, or -0.0 and another), and NaN (numpy's NaN rule), against
    ``np.median(samples, axis=1)`` compared bit for bit, sign of zero included."""
    rng = np.random.default_rng(n)
    samples = rng.normal(size=(4, n, 3)) * 10.0 ** rng.integers(-3, 4, size=(4, 1, 3))
    samples[1] = np.round(samples[1])  # ties
    samples[2, 0, 0] = np.inf
    samples[3, :, 2] = -0.0  # numpy's median of negative zeros is +0.0
    samples[0, : (n + 1) // 2, 2] = -0.0
    cases = [samples]
    with_nan = samples.copy()
    with_nan[3, n // 2, 1] = np.nan
    cases.append(with_nan)
    for case in cases:
        got, want = sample_median(case), np.median(case, axis=1)
        assert got.shape == want.shape == (4, 3)
        np.testing.assert_array_equal(got.view(np.int64), want.view(np.int64))
