"""Exact behaviour of the risk read off R and of the ``value`` / ``channelwise`` correctors on
small hand-built invariant sets, where test_value.py (on the shipped R) leaves it open: the
longitudinal share's edge cases (no gap, a gap below one metre, speeds off R's grid), R's
boundary counted inside, the checks' messages, the documented defaults (``grid=9``, the
calibrated set), the candidates' layout and validity, the riskiest gap as the smallest gap
inside ``R_long``, the counts and flags of a correction, and the fallback of ``_argmax_inside``.

The hand-built R has lateral nodes every 1 m (``d_L``) and 0.2 rad (``theta``) with
``V_lat = |d_L| + w(theta)``, ``w = 1, 0.5, 0, 0.5, 1`` at ``theta = -0.4 .. 0.4``, ``d_lim = 1``,
and a constant required gap ``g`` over speed nodes 0, 20, 40 m/s (the speeds used lie on nodes,
so ``g`` is read exactly).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from percorr.contracts import SampleSet
from percorr.errors import ConfigError
from percorr.runtime.invariant import BoxInvariantSet, GridInvariantSet
from percorr.runtime.value import ValueCorrector, ValueRisk, _argmax_inside
from percorr.types import (
    D_F,
    D_L,
    P_E,
    P_F,
    STATE_DIM,
    STATE_NAMES,
    THETA,
    V_E,
    V_F,
    observation_from_state,
)

NAMES = ("theta", "d_L", "d_F")
COLS = [THETA, D_L, D_F]
SPEEDS = np.array([0.0, 20.0, 40.0])


def _r(gap: float = 2.5, length: float = 5.0, **kwargs) -> GridInvariantSet:
    d = np.linspace(-2.0, 2.0, 5)
    t = np.linspace(-0.4, 0.4, 5)
    lat = np.abs(d)[:, None] + np.array([1.0, 0.5, 0.0, 0.5, 1.0])[None, :]
    return GridInvariantSet(
        d, t, lat, 1.0, SPEEDS, SPEEDS, np.full((3, 3), gap), 0.0, length, **kwargs
    )


R = _r()  # need = W + g = 7.5 m at any node speeds


class _Contract:
    """A contract over ``names`` whose set is a fixed box around ``y``; it records which set
    (calibrated or raw) it was asked for."""

    def __init__(self, names: tuple[str, ...] = NAMES, half: float = 0.1) -> None:
        self.x_names = names
        self.half = half
        self.asked: list[bool] = []

    def predict_set(self, Y: np.ndarray, *, calibrated: bool = True) -> SampleSet:
        self.asked.append(calibrated)
        y = np.asarray(Y, dtype=np.float64)[:, : len(self.x_names)]
        return _set(y - self.half, y + self.half, self.x_names)


def _set(
    lo: np.ndarray,
    hi: np.ndarray,
    names: tuple[str, ...] = NAMES,
    samples: np.ndarray | None = None,
    quantile: float = 0.0,
) -> SampleSet:
    if samples is None:
        samples = np.stack([lo + 0.25 * (hi - lo), lo + 0.75 * (hi - lo)], axis=1)
    return SampleSet(samples, lo, hi, names, np.ones(lo.shape[1]), quantile, True)


def _context(b: int, v: float = 20.0) -> np.ndarray:
    ctx = np.zeros((b, STATE_DIM))
    ctx[:, P_E], ctx[:, P_F] = 3.0, 4.0  # not read by R: they only travel along
    ctx[:, V_E], ctx[:, V_F] = v, v
    return ctx


def _state(d_l: float, theta: float, d_f: float, v_e: float = 20.0) -> np.ndarray:
    x = np.zeros(STATE_DIM)
    x[D_L], x[THETA], x[D_F], x[V_E], x[V_F] = d_l, theta, d_f, v_e, 20.0
    return x


# ------------------------------------------------------------------------------ ValueRisk
def test_longitudinal_share_at_its_edges_without_warnings() -> None:
    """``(W + g) / d_F`` for a gap below one metre, ``inf`` for no gap or a negative one, and
    ``inf`` (not NaN, which an argmax would take for the riskiest) when the speeds leave R's
    grid and ``d_F`` is infinite; none of it warns.

    Kills: the division's ``where=d_F > 0`` dropped (a negative share), made ``>= 0`` (a
    division by zero warns) or ``> 1`` (``d_F = 0.5`` read as no gap), the NaN clean-up dropped
    (``np.where(None, ...)``) and the ``errstate(invalid="ignore")`` weakened to ``None``."""
    x = np.array(
        [
            _state(0.0, 0.0, 0.5),
            _state(0.0, 0.0, 15.0),
            _state(0.0, 0.0, 0.0),
            _state(0.0, 0.0, -3.0),
            _state(0.0, 0.0, np.inf, v_e=50.0),
            _state(0.0, 0.0, 30.0, v_e=50.0),
        ]
    )
    risk = ValueRisk(R)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        share = risk.longitudinal(x)
        j = risk(x)
    np.testing.assert_array_equal(share, [15.0, 0.5, np.inf, np.inf, np.inf, np.inf])
    np.testing.assert_array_equal(j, [15.0, 0.5, np.inf, np.inf, np.inf, np.inf])  # V_lat = 0


def test_a_state_on_r_lat_boundary_is_inside() -> None:
    """``R_lat = {V_lat <= d_lim}`` is closed: the node ``d_L = 1, theta = 0`` with
    ``V_lat = d_lim`` exactly is inside (share exactly 1), its neighbour 0.2 rad off is not,
    as ``R.contains`` says. Kills ``lat >= 0`` made strict in :meth:`ValueRisk.inside`."""
    x = np.array([[_state(1.0, 0.0, 30.0), _state(1.0, 0.2, 30.0), _state(1.0, 0.0, 7.5)]])
    lat, gap = ValueRisk(R).inside(x)
    np.testing.assert_array_equal(lat, [[True, False, True]])
    np.testing.assert_array_equal(gap, [[True, True, True]])
    np.testing.assert_allclose(ValueRisk(R).lateral(x), [[1.0, 1.5, 1.0]], rtol=1e-15, atol=0)
    np.testing.assert_array_equal(R.contains(x), [[True, False, True]])


# ------------------------------------------------------------------------------ settings
_OTHER_LAYOUT = ("v_E", "v_F", "theta", "d_L", "d_F")


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"choice": "riskiest"}, "choice must be one of value, channelwise, got 'riskiest'"),
        (
            {"state_names": ("a", "b", "c", "d", "e", "f", "g")},
            "ValueCorrector works on the full 7-column state",
        ),
        (
            {"invariant_set": BoxInvariantSet(np.zeros(STATE_DIM), np.ones(STATE_DIM))},
            "ValueCorrector needs a GridInvariantSet (a product R)",
        ),
        (
            {"invariant_set": _r(state_names=_OTHER_LAYOUT)},
            f"ValueCorrector reads the ACC layout {list(STATE_NAMES)}; this R reads "
            f"{list(_OTHER_LAYOUT)}: build the GridInvariantSet over that layout (its lane "
            "width and vehicle length are its own arguments)",
        ),
        ({"grid": 1}, "grid must be >= 2, got 1"),
        (
            {"contract": _Contract(("theta", "d_L", "gap"))},
            "contract columns ['gap'] are not state columns",
        ),
    ],
)
def test_value_corrector_settings_are_checked_with_their_message(kwargs, message: str) -> None:
    """Kills: each check's message replaced (``ConfigError(None)``), re-cased or padded, the
    choices joined by another separator, and the column check skipped (``missing = None``:
    ``STATE_NAMES.index`` then fails with a ValueError instead)."""
    args = {"contract": _Contract(), "invariant_set": R, **kwargs}
    with pytest.raises(ConfigError) as info:
        ValueCorrector(**args)
    assert str(info.value) == message


def test_value_corrector_defaults() -> None:
    """The documented defaults: ``channelwise``, ``grid = 9`` (81 lattice candidates after the
    samples, then the riskiest gap), the 7-column layout (read by
    :class:`~percorr.experiment.corrected.CorrectedObserver`), and the smallest grid 2 is
    accepted. Kills ``grid`` defaulting to 10, ``grid < 2`` made ``<= 2`` or ``< 3``, and
    ``state_names`` not kept."""
    vc = ValueCorrector(_Contract(), R)
    assert vc.choice == "channelwise"
    assert vc.state_names == STATE_NAMES
    lo = np.array([[-0.1, -0.5, 10.0]])
    cand, valid = vc.candidate_states(_set(lo, lo + 0.2), _context(1))
    assert cand.shape == (1, 2 + 81 + 1, STATE_DIM) and valid.shape == (1, 84)
    small = ValueCorrector(_Contract(), R, grid=2)
    assert small.candidate_states(_set(lo, lo + 0.2), _context(1))[0].shape == (1, 7, STATE_DIM)


def test_correct_uses_the_calibrated_set_unless_told_otherwise() -> None:
    """``calibrated=True`` by default: ``correct`` asks the contract for the calibrated set;
    with ``calibrated=False`` for the raw one. Kills the default flipped, the flag not kept
    (``None``) and not passed on."""
    y = np.array([[0.0, 0.0, 30.0]])
    default = _Contract()
    ValueCorrector(default, R).correct(y, _context(1))
    assert default.asked == [True]
    raw = _Contract()
    ValueCorrector(raw, R, calibrated=False).correct(y, _context(1))
    assert raw.asked == [False]


# ------------------------------------------------------------------------------ candidates
def test_candidates_layout_and_validity() -> None:
    """``(B, N + g**2 + 1, 7)`` candidates in the documented order, on three boxes: an
    ordinary one, one whose upper gap is exactly R_long's edge (``W + g = 7.5`` m: the riskiest
    gap is on the box and valid), and an empty one (``theta`` lower above upper, samples
    outside it: nothing is valid).

    * the N samples on the contract's columns, the context elsewhere;
    * the ``g x g`` lattice over the box's ``(theta, d_L)`` (ends included), the other
      columns at the box centre, ``d_F`` at the centre of the box's part inside R_long;
    * the box centre with the riskiest gap.

    Kills: an extra candidate (``m = n + g*g + 2``), samples, lattice columns or lattice gap
    not written (``None``), the lattice stretched wrongly (``linspace(1, 1)``, ``t / (hi -
    lo)``), its gap miscomputed (``0.5 / ...``, ``max - hi``), the riskiest gap written over
    another candidate (``cand[:, +1]``, ``cand[:, -2]``), the samples' validity dropped, the
    empty box's validity overwritten (``=`` for ``&=``), and ``gap <= hi`` made strict."""
    lo = np.array([[-0.1, -0.5, 4.0], [0.0, 1.0, 2.0], [0.1, 0.0, 10.0]])
    hi = np.array([[0.1, 0.5, 20.0], [0.2, 1.5, 7.5], [-0.1, 0.2, 12.0]])
    samples = np.array(
        [
            [[0.05, 0.25, 6.0], [-0.05, -0.4, 19.0]],
            [[0.1, 1.2, 3.0], [0.15, 1.4, 7.0]],
            [[0.0, 0.1, 11.0], [0.0, 0.1, 11.5]],
        ]
    )
    pset = _set(lo, hi, samples=samples, quantile=-0.01)
    ctx = _context(3)
    g = 3
    cand, valid = ValueCorrector(_Contract(), R, grid=g).candidate_states(pset, ctx)
    n = 2
    assert cand.shape == (3, n + g * g + 1, STATE_DIM)
    others = [P_E, P_F, V_E, V_F]
    np.testing.assert_array_equal(
        cand[..., others], np.broadcast_to(ctx[:, None, others], (3, 12, 4))
    )
    np.testing.assert_array_equal(cand[:, :n][..., COLS], samples)
    centre = 0.5 * (lo + hi)
    for row in (0, 1):
        lat = cand[row, n : n + g * g]
        th = np.linspace(lo[row, 0], hi[row, 0], g)
        dl = np.linspace(lo[row, 1], hi[row, 1], g)
        want = np.array([[a, b] for a in th for b in dl])
        got = lat[:, [THETA, D_L]]
        order = np.lexsort(np.round(got.T[::-1], 12))
        worder = np.lexsort(np.round(want.T[::-1], 12))
        np.testing.assert_allclose(got[order], want[worder], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(cand[0, n : n + g * g, D_F], 0.5 * (7.5 + 20.0))
    np.testing.assert_array_equal(cand[1, n : n + g * g, D_F], 7.5)
    np.testing.assert_array_equal(cand[:, -1][:, COLS[:2]], centre[:, :2])
    np.testing.assert_array_equal(cand[:2, -1, D_F], [7.5, 7.5])
    expected = np.ones((3, 12), dtype=bool)
    expected[2] = False
    np.testing.assert_array_equal(valid, expected)


def test_the_context_is_needed_exactly_for_the_columns_the_contract_does_not_cover() -> None:
    """Without a context a contract over ``theta, d_L, d_F`` is refused with the message
    naming what it covers; a contract over all 7 columns needs none (its candidates are its
    samples). Kills the two conditions of the test flipped or joined by ``or``, the zero base
    not built (``None``, ``np.zeros(None)``) and the covered names not passed on."""
    lo = np.array([[-0.1, -0.5, 10.0]])
    with pytest.raises(ConfigError, match=r"the contract covers only \['theta', 'd_L', 'd_F'\]"):
        ValueCorrector(_Contract(), R).candidate_states(_set(lo, lo + 0.2), None)
    full_lo = _state(0.0, 0.0, 30.0)[None] - 0.1
    full = _set(full_lo, full_lo + 0.2, STATE_NAMES)
    vc = ValueCorrector(_Contract(STATE_NAMES), R, grid=2)
    cand, valid = vc.candidate_states(full, None)
    np.testing.assert_array_equal(cand[:, :2], full.samples)
    assert cand.shape == (1, 2 + 4 + 1, STATE_DIM) and valid.all()


@pytest.mark.parametrize(("length", "gap"), [(5.0, 2.5), (9.762437057077042, 16.167204779120436)])
def test_the_riskiest_gap_is_the_smallest_gap_inside_r_long(length: float, gap: float) -> None:
    """The gap ``channelwise`` takes from a box reaching below R_long is the smallest
    ``d_F`` inside R_long: exactly ``W + g`` when that sum is exact (``5 + 2.5``); where
    ``d_F - W - g`` rounds below 0 at ``W + g`` by more than half a rounding unit
    (``W = 9.76..., g = 16.17...``) a few rounding units above it, inside R_long.

    Kills: ``W - g`` for ``W + g`` (repaired by the loop, but not to the smallest gap), the
    inward step taken at a zero margin (``<= 0``) and in the wrong direction (``gap +
    margin``: the gap stays outside R_long and the lattice's gap is taken instead)."""
    inv = _r(gap=gap, length=length)
    lo = np.array([[-0.05, -0.2, 1.0]])
    hi = np.array([[0.05, 0.2, 40.0]])
    out = ValueCorrector(_Contract(), inv, grid=3).correct_set(_set(lo, hi), lo, _context(1))
    assert not out.fallback.any()
    x = out.x_hat.copy()
    assert inv.margins(x)[1][0] >= 0.0
    if gap == 2.5:
        assert x[0, D_F] == 7.5
        x[0, D_F] = np.nextafter(7.5, -np.inf)
    else:
        np.testing.assert_allclose(x[0, D_F], length + gap, rtol=1e-15, atol=0)
        x[0, D_F] = length + gap
    assert inv.margins(x)[1][0] < 0.0


# ------------------------------------------------------------------------------ corrections
def _three_boxes() -> tuple[np.ndarray, np.ndarray]:
    """Row 0 laterally inside but entirely too close; row 1 entirely off R_lat but far enough;
    row 2 deep inside R."""
    lo = np.array([[-0.05, -0.2, 2.0], [-0.05, 1.5, 30.0], [-0.05, -0.2, 30.0]])
    hi = np.array([[0.05, 0.2, 6.0], [0.05, 1.9, 40.0], [0.05, 0.2, 40.0]])
    return lo, hi


@pytest.mark.parametrize("choice", ["value", "channelwise"])
def test_counts_flags_and_observation_of_a_correction(choice: str) -> None:
    """On the three boxes of :func:`_three_boxes` (grid 3: 2 + 9 + 1 = 12 candidates): rows 0
    and 1 have no candidate inside R (for ``channelwise``: none inside R_long, none inside
    R_lat) and are flagged, row 2 has all 12 inside; ``n_inside`` is ``(B,) int64`` per row,
    ``y_hat`` is ``h*(x_hat)``, and ``__call__`` returns that ``y_hat``.

    Kills: ``n_inside`` summed over the whole batch (``axis=None``, in either channel of
    ``channelwise``), not returned or not int64 (``astype(None)``), the lateral argmax given no
    validity (``None``: fails on the row off R_lat), ``y_hat`` not computed or not returned,
    and every mutant of ``__call__``."""
    lo, hi = _three_boxes()
    vc = ValueCorrector(_Contract(), R, choice, grid=3)  # type: ignore[arg-type]
    out = vc.correct_set(_set(lo, hi), lo, _context(3))
    np.testing.assert_array_equal(out.n_inside, [0, 0, 12])
    assert out.n_inside.dtype == np.int64
    np.testing.assert_array_equal(out.fallback, [True, True, False])
    assert out.y_hat is not None
    np.testing.assert_array_equal(out.y_hat, observation_from_state(out.x_hat))
    # row 1 falls back to its laterally riskiest valid candidate: the box's far d_L edge
    assert out.x_hat[1, D_L] == 1.9
    y = 0.5 * (lo + hi)
    contract = _Contract(half=0.05)
    called = ValueCorrector(contract, R, choice, grid=3)(y, _context(3))  # type: ignore[arg-type]
    expected = ValueCorrector(contract, R, choice, grid=3).correct(y, _context(3))  # type: ignore[arg-type]
    assert expected.y_hat is not None
    np.testing.assert_array_equal(called, expected.y_hat)


@pytest.mark.parametrize("choice", ["value", "channelwise"])
def test_a_flagged_row_below_r_long_still_chooses_a_state_of_its_set(choice: str) -> None:
    """Row 0 of :func:`_three_boxes` (``d_F`` 2-6 m, R_long needs 7.5 m) has no candidate
    inside R_long and is flagged; its ``x_hat`` must still lie in the set's box, so the
    controller is never told of a gap larger than any the set allows. Fails if the lattice's
    gap is taken from above the box (``(7.5 + 6) / 2 = 6.75 m``) or the clip to the box's top
    is dropped; rows with a part inside R_long keep the centre of that part."""
    lo, hi = _three_boxes()
    vc = ValueCorrector(_Contract(), R, choice, grid=3)  # type: ignore[arg-type]
    cand, _ = vc.candidate_states(_set(lo, hi), _context(3))
    np.testing.assert_array_equal(cand[0, 2:11, D_F], np.full(9, 6.0))
    np.testing.assert_array_equal(cand[2, 2:11, D_F], np.full(9, 35.0))
    out = vc.correct_set(_set(lo, hi), lo, _context(3))
    assert out.fallback[0]
    x = out.x_hat[:, COLS]
    assert np.all((x >= lo) & (x <= hi)), x


def test_argmax_inside_falls_back_to_the_riskiest_valid_candidate() -> None:
    """Three rows of four candidates: a row with candidates inside takes its riskiest inside
    one (not the riskier one outside); a row with none inside takes its riskiest *valid* one
    (not the riskiest invalid one) and is flagged; a row with nothing valid takes its riskiest
    candidate and is flagged.

    Kills every mutant of the fallback branch: the branch skipped when some row needs it, the
    pool not built or built of everything, of nothing, or over the whole batch (``axis=None``,
    no ``axis``), the pool's ``keepdims`` dropped (a broadcast error), the rows with candidates
    inside overwritten, the argmax over the flat array, and invalid candidates scored ``+inf``
    instead of ``-inf``."""
    j = np.array([[5.0, 1.0, 2.0, 9.0], [1.0, 3.0, 9.0, 0.0], [1.0, 2.0, 7.0, 3.0]])
    inside = np.array([[False, True, True, False], [False] * 4, [False] * 4])
    valid = np.array([[True] * 4, [True, True, False, False], [False] * 4])
    idx, flag = _argmax_inside(j, inside, valid)
    np.testing.assert_array_equal(idx, [2, 1, 2])
    np.testing.assert_array_equal(flag, [False, True, True])
    idx, flag = _argmax_inside(j[:1], inside[:1], valid[:1])  # no row falls back
    np.testing.assert_array_equal(idx, [2])
    np.testing.assert_array_equal(flag, [False])
