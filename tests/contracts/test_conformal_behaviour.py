"""Exact behaviour of :mod:`percorr.contracts.conformal`: the range and count checks of the
split-conformal quantile, Clopper-Pearson and the cluster bootstrap and their messages, the
interval's confidence and defaults, :func:`conformance` on faces and on sets opened at a target
cap (open share, bounded widths, capped size), the per-column scores and the per-column
inflation with its degenerate columns and its record, on hand-built inputs whose answers are
written out here.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from scipy import stats

from percorr.contracts import SampleSet, clopper_pearson, conformal_quantile, conformance
from percorr.contracts.conformal import (
    cluster_bootstrap,
    column_scores,
    per_column_inflation,
)
from percorr.contracts.transform import ContractTransform
from percorr.errors import ConfigError


# ---------------------------------------------------------------------------- quantile, CP
@pytest.mark.parametrize("level", [0.0, -0.1, 1.0])
def test_quantile_refuses_a_level_outside_the_open_unit_interval(level: float) -> None:
    """Kills: ``0 < level`` made ``0 <= level`` (a level of 0 returning the largest score)."""
    with pytest.raises(ConfigError, match=rf"^confidence_level must be in \(0, 1\), got {level}$"):
        conformal_quantile(np.arange(50.0), level)


@pytest.mark.parametrize(("k", "n"), [(0, 0), (3, 2), (-1, 5), (0, -1)])
def test_clopper_pearson_refuses_impossible_counts(k: int, n: int) -> None:
    """Kills: the check's ``or`` made ``and``, ``n <= 0`` made ``n < 0``, its message dropped
    (scipy's own error, or none, would reach the user instead)."""
    with pytest.raises(ConfigError, match=rf"^need 0 <= k <= n and n > 0, got k={k}, n={n}$"):
        clopper_pearson(k, n)


def test_clopper_pearson_of_one_pair_and_at_another_confidence() -> None:
    """Kills: ``n <= 0`` made ``n <= 1`` (a single pair refused), the ``confidence`` argument not
    passed on (scipy's 0.95 used whatever the caller asks)."""
    lo, hi = clopper_pearson(1, 1)
    assert lo == pytest.approx(0.025, abs=1e-12) and hi == 1.0
    # the exact interval: beta quantiles at (1 -+ confidence) / 2
    lo, hi = clopper_pearson(5, 10, 0.9)
    assert lo == pytest.approx(stats.beta.ppf(0.05, 5, 6), rel=1e-9)
    assert hi == pytest.approx(stats.beta.ppf(0.95, 6, 5), rel=1e-9)
    assert clopper_pearson(5, 10, 0.5)[1] - clopper_pearson(5, 10, 0.5)[0] < hi - lo


# ---------------------------------------------------------------------------- conformance
NAMES = ("a", "b")
LOWER = np.array([[0.0, 2.0], [1.0, 4.0], [0.0, 0.0]])
UPPER = np.array([[1.0, 1000.0], [2.0, 8.0], [0.5, 1000.0]])  # "b" opened in sets 0 and 2
CAPPED = ContractTransform(target_caps=(("b", 10.0),), sentinel=1000.0)


def _sets(lower: np.ndarray = LOWER, upper: np.ndarray = UPPER) -> SampleSet:
    return SampleSet(np.zeros((3, 2, 2)), lower, upper, NAMES, np.array([1.0, 2.0]))


def test_conformance_counts_the_faces_inside_per_column_and_jointly() -> None:
    """Kills: ``lower <= x`` or ``upper >= x`` made strict, the per-column counts summed over
    the wrong axis or stored as floats, the shape check's message dropped."""
    x = np.array([[0.0, 2.0], [2.0, 8.0], [0.6, 5.0]])  # lower face, upper face, "a" missed
    rep = conformance(_sets(), x)
    assert (rep.n, rep.k, rep.coverage) == (3, 2, 2 / 3)
    assert (rep.ci_low, rep.ci_high) == clopper_pearson(2, 3)
    np.testing.assert_array_equal(rep.per_dim_k, [2, 3])
    assert rep.per_dim_k.dtype.kind == "i"  # counts
    np.testing.assert_allclose(rep.per_dim, [2 / 3, 1.0])
    with pytest.raises(
        ConfigError, match=r"^true states have shape \(3, 3\), sets expect \(3, 2\)$"
    ):
        conformance(_sets(), np.zeros((3, 3)))


def test_conformance_of_sets_opened_at_a_target_cap() -> None:
    """Kills, in the capped branch: the capped side ``min(upper, cap) - lower`` made a sum or
    floored at 1; the bounded mean summed over every column (``axis=None``), over the opened
    sides (``where(None, ...)``, fill 1) or divided by all the sets; the capped size averaged
    over the whole array or the wrong axis, multiplied by the scale, floored at 1."""
    rep = conformance(_sets(), np.zeros((3, 2)), transform=CAPPED)
    np.testing.assert_allclose(rep.open_share, [0.0, 2 / 3])
    np.testing.assert_allclose(rep.mean_width, [2.5 / 3, (998.0 + 4.0 + 1000.0) / 3])
    # "a" is never opened (no cap): all three sides; "b" only in set 1, width 4
    np.testing.assert_allclose(rep.mean_width_bounded, [2.5 / 3, 4.0])
    assert rep.mean_width_bounded.dtype == np.float64
    # capped sides (1, 8), (1, 4), (0.5, 10) over the scale (1, 2): geometric means 2, sqrt 2,
    # sqrt 2.5
    assert rep.mean_size_capped == pytest.approx((2.0 + math.sqrt(2.0) + math.sqrt(2.5)) / 3)
    plain = conformance(_sets(), np.zeros((3, 2)))
    assert plain.open_share.tolist() == [0.0, 0.0]
    np.testing.assert_allclose(plain.mean_width_bounded, plain.mean_width)


def test_a_column_open_in_every_set_has_no_bounded_width_and_no_warning() -> None:
    """Kills: the ``errstate(invalid="ignore")`` around ``0 / 0`` lost (a RuntimeWarning for
    every report of a column opened in every set, documented as NaN)."""
    upper = UPPER.copy()
    upper[1, 1] = 2000.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rep = conformance(_sets(upper=upper), np.zeros((3, 2)), transform=CAPPED)
    assert rep.mean_width_bounded[0] == pytest.approx(2.5 / 3)
    assert math.isnan(rep.mean_width_bounded[1])
    np.testing.assert_allclose(rep.open_share, [0.0, 1.0])


# ---------------------------------------------------------------------------- cluster bootstrap
@pytest.mark.parametrize(
    ("covered", "groups", "confidence", "message"),
    [
        ([], [], 0.95, r"covered and groups must be \(n,\) arrays of one length, got \(0,\)"),
        ([True, False, True], [0, 1], 0.95, r"covered and groups must be \(n,\) arrays of one"),
        ([True], [0], 0.95, "a cluster bootstrap needs at least 2 groups"),
        ([True, True], [3, 3], 0.95, "a cluster bootstrap needs at least 2 groups"),
        ([True, False], [0, 1], 0.0, r"confidence must be in \(0, 1\), got 0.0"),
        ([True, False], [0, 1], 1.0, r"confidence must be in \(0, 1\), got 1.0"),
        ([True, False], [0, 1], 1.5, r"confidence must be in \(0, 1\), got 1.5"),
    ],
)
def test_cluster_bootstrap_refuses_with_its_message(covered, groups, confidence, message) -> None:
    """Kills: the shape check's ``or`` made ``and`` or its ``size == 0`` made ``== 1``, the
    confidence range widened (``<=``, ``< 2``), each message replaced or dropped."""
    with pytest.raises(ConfigError, match=f"^{message}"):
        cluster_bootstrap(np.asarray(covered, dtype=bool), np.asarray(groups), confidence)


def _uneven_episodes() -> tuple[np.ndarray, np.ndarray]:
    """30 episodes of 1..30 pairs, about 80 % covered."""
    groups = np.repeat(np.arange(30), np.arange(1, 31))
    return (np.arange(groups.size) * 7919) % 10 < 8, groups


def test_cluster_bootstrap_defaults_are_2000_draws_from_seed_0() -> None:
    """Kills: the documented defaults ``n_boot=2000`` or ``seed=0`` changed."""
    covered, groups = _uneven_episodes()
    got = cluster_bootstrap(covered, groups)
    assert got == cluster_bootstrap(covered, groups, 0.95, n_boot=2000, seed=0)
    assert got != cluster_bootstrap(covered, groups, n_boot=2001)
    assert got != cluster_bootstrap(covered, groups, seed=1)


def test_cluster_bootstrap_draws_every_group() -> None:
    """Kills: groups drawn from ``1..m-1`` (the first group never resampled): with one covered
    and one missed episode a resample can be either, so the interval is all of ``[0, 1]``."""
    covered = np.repeat([True, False], 10)
    assert cluster_bootstrap(covered, np.repeat([0, 1], 10)) == (0.0, 1.0)
    assert cluster_bootstrap(covered, np.repeat([5, 2], 10)) == (0.0, 1.0)


@pytest.mark.parametrize("confidence", [0.5, 0.9])
def test_cluster_bootstrap_takes_the_central_percentiles(confidence: float) -> None:
    """Kills: the tail ``(1 - confidence) / 2`` divided by another number: with one pair per
    group (the ordinary bootstrap) of 200 covered pairs out of 400 the interval is the central
    ``confidence`` range of Binomial(400, 1/2) / 400."""
    covered = np.arange(400) < 200
    lo, hi = cluster_bootstrap(covered, np.arange(400), confidence)
    a = (1.0 - confidence) / 2.0
    ref = stats.binom.ppf([a, 1.0 - a], 400, 0.5) / 400
    assert lo == pytest.approx(ref[0], abs=0.003) and hi == pytest.approx(ref[1], abs=0.003)


# ---------------------------------------------------------------------------- per-column scores
def test_column_scores_are_the_signed_excess_per_column() -> None:
    """Kills: either side of ``max(lo - x, x - hi)`` with its sign flipped."""
    lower = np.array([[1.0, -2.0], [0.0, 0.0]])
    upper = np.array([[3.0, 2.0], [1.0, 4.0]])
    x = np.array([[2.5, 5.0], [-1.0, 1.0]])
    np.testing.assert_array_equal(column_scores(lower, upper, x), [[-0.5, 3.0], [1.0, -1.0]])


# scale rows (mask True): column "a" constant, column "b" with median 1 and 75 % quantile 1.5
SCALE_ROWS = np.array([[0.0, 0.0], [0.0, 0.5], [0.0, 1.0], [0.0, 1.5], [0.0, 2.0]])
CAL_ROWS = np.array([[0.0, 1.0], [0.5, 1.5], [-0.5, 2.0]])  # normalised maxima 0, 1, 2


def _mixed(scale: np.ndarray, cal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rows interleaved, with the mask of the scale rows."""
    scores = np.concatenate([scale, cal])
    order = np.array([0, 5, 1, 2, 6, 3, 7, 4])
    return scores[order], order < 5


def test_per_column_inflation_of_a_degenerate_column() -> None:
    """Kills: a column without spread given another floor than the smallest positive spread
    (``None``, always ``1.0``, the positive spreads taken as those above 1), the record's keys
    renamed, the rows counted on the wrong axis."""
    scores, rows = _mixed(SCALE_ROWS, CAL_ROWS)
    q, record = per_column_inflation(scores, 0.75, rows)
    # scale (0.5, 0.5); t = 3rd smallest of (0, 1, 2); q = median + t * scale
    np.testing.assert_allclose(q, [1.0, 2.0])
    assert q.dtype == np.float64
    assert record == {
        "median": [0.0, 1.0],
        "scale": [0.5, 0.5],
        "threshold": 2.0,
        "scale_rows": 5,
        "calibration_rows": 3,
    }


def test_per_column_inflation_with_no_spread_at_all_uses_a_unit_scale() -> None:
    """Kills: the floor of columns that all lack spread changed from 1 (``2.0``), or looked up
    in the empty set of positive spreads (``or True``)."""
    scale = np.array([[1.0, -1.0]] * 4)
    cal = np.array([[1.5, -1.0], [1.0, 0.0], [2.0, -0.5]])
    scores = np.concatenate([scale, cal])
    q, record = per_column_inflation(scores, 0.75, np.arange(7) < 4)
    assert record["scale"] == [1.0, 1.0] and record["threshold"] == 1.0
    np.testing.assert_allclose(q, [2.0, 0.0])


def test_per_column_inflation_reads_a_zero_one_mask_as_a_mask() -> None:
    """Kills: the mask not converted to bool (``dtype=None``), which turns ``[0, 1, ...]`` into
    row numbers (and ``~`` into negative ones)."""
    scores, rows = _mixed(SCALE_ROWS, CAL_ROWS)
    q_bool, rec_bool = per_column_inflation(scores, 0.75, rows)
    q_int, rec_int = per_column_inflation(scores, 0.75, rows.astype(int).tolist())
    np.testing.assert_array_equal(q_int, q_bool)
    assert rec_int == rec_bool


def test_per_column_inflation_with_the_fewest_scale_rows() -> None:
    """Kills: ``>= 2`` scale rows made ``> 2`` or ``>= 3``; the message's count read off the
    columns (``shape[1]``)."""
    scores = np.array([[0.0, 0.0, 0.0], [2.0, 2.0, 2.0], [1.0, 1.0, 1.0], [0.5, 0.5, 0.5]])
    q, record = per_column_inflation(scores, 0.5, np.array([True, True, False, False]))
    # median 1, spread (the 50 % quantile minus the median) 0 -> unit scale; t = 2nd of (0, -0.5)
    assert record["scale_rows"] == 2 and record["calibration_rows"] == 2
    np.testing.assert_allclose(q, [1.0, 1.0, 1.0])
    with pytest.raises(ConfigError, match=r"^per-column scaling needs >= 2 scale rows, got 1$"):
        per_column_inflation(scores, 0.5, np.array([True, False, False, False]))


@pytest.mark.parametrize(
    ("shape", "rows", "message"),
    [
        ((8,), 8, r"scores must be \(n, D\) and scale_rows \(n,\), got \(8,\), \(8,\)"),
        ((8, 2), 7, r"scores must be \(n, D\) and scale_rows \(n,\), got \(8, 2\), \(7,\)"),
    ],
)
def test_per_column_inflation_refuses_misshapen_inputs(shape, rows: int, message: str) -> None:
    """Kills: the shape check's ``or`` made ``and``, its message dropped."""
    with pytest.raises(ConfigError, match=f"^{message}$"):
        per_column_inflation(np.zeros(shape), 0.75, np.arange(rows) < 4)
