import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from percorr.contracts import SampleSet, box_score, clopper_pearson, conformal_quantile, conformance
from percorr.errors import ConfigError


def test_quantile_is_the_kth_smallest_score():
    scores = np.arange(1.0, 20.0)  # n = 19, (n + 1) * 0.9 = 18 -> 18th smallest = 18
    assert conformal_quantile(scores[::-1], 0.9) == 18.0
    scores = np.arange(1.0, 101.0)  # n = 100: ceil(101 * 0.9) = ceil(90.9) = 91
    assert conformal_quantile(scores, 0.9) == 91.0
    with pytest.raises(ConfigError, match=r"too few .*need at least 9"):
        conformal_quantile(np.arange(8.0), 0.9)
    with pytest.raises(ConfigError, match="confidence_level"):
        conformal_quantile(scores, 1.0)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(-5, 5, allow_nan=False), min_size=20, max_size=200),
    st.floats(0.5, 0.95),
)
def test_quantile_covers_at_least_k_calibration_scores(scores, level):
    s = np.asarray(scores)
    q = conformal_quantile(s, level)
    k = math.ceil((s.size + 1) * level - 1e-12)
    assert int((s <= q).sum()) >= k


def test_clopper_pearson_matches_reference():
    lo, hi = clopper_pearson(912, 1000)
    assert round(lo, 3) == 0.893 and round(hi, 3) == 0.929
    assert clopper_pearson(0, 10)[0] == 0.0
    assert clopper_pearson(10, 10)[1] == 1.0


def test_box_score_is_the_worst_normalised_excess():
    lo = np.array([[0.0, 10.0]])
    hi = np.array([[1.0, 20.0]])
    scale = np.array([0.5, 5.0])
    # inside: minus the normalised distance to the nearest face (min over dims of distance)
    assert box_score(lo, hi, np.array([[0.5, 15.0]]), scale)[0] == pytest.approx(-1.0)
    # outside in dim 1 by 10 (2 std) and inside dim 0
    assert box_score(lo, hi, np.array([[0.5, 30.0]]), scale)[0] == pytest.approx(2.0)
    assert box_score(lo, hi, np.array([[-1.0, 30.0]]), scale)[0] == pytest.approx(2.0)
    assert box_score(lo, hi, np.array([[-2.0, 30.0]]), scale)[0] == pytest.approx(4.0)


def test_conformance_counts_and_sizes():
    b = 4
    lower = np.tile([0.0, 0.0], (b, 1))
    upper = np.array([[1.0, 2.0], [1.0, 2.0], [2.0, 2.0], [4.0, 1.0]])
    samples = np.zeros((b, 3, 2))
    pset = SampleSet(samples, lower, upper, ("a", "b"), np.array([1.0, 2.0]))
    x = np.array([[0.5, 1.0], [1.5, 1.0], [1.5, 2.5], [3.0, 0.5]])
    rep = conformance(pset, x)
    assert (rep.n, rep.k) == (4, 2)
    np.testing.assert_allclose(rep.per_dim, [0.75, 0.75])
    np.testing.assert_allclose(rep.mean_width, [2.0, 1.75])
    # size: geometric mean of widths / scale: rows (1, 1), (1, 1), (2, 1), (4, 0.5)
    expected = np.mean([1.0, 1.0, math.sqrt(2.0), math.sqrt(2.0)])
    assert rep.mean_size == pytest.approx(expected)
    assert pset.volume().tolist() == [2.0, 2.0, 4.0, 4.0]
    assert pset.contains(x).tolist() == [True, False, False, True]
