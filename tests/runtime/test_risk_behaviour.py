"""Exact behaviour of :class:`~percorr.runtime.risk.RiskFunction`, the risk ``J`` the corrector
maximises: the checks on construction and their messages, the fields it stores, the boundary
``x^u`` read by :meth:`~RiskFunction.from_unsafe_boundary` and :meth:`~RiskFunction.paper` (and
their overrides), ``J`` on one, several, non-adjacent or no weighted columns, and the riskiest
point of a box, on hand-built functions whose answers are written out here.
"""

from __future__ import annotations

import itertools
import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from percorr.errors import ConfigError
from percorr.runtime.risk import RiskFunction
from percorr.types import D_F, D_L, THETA

INF = math.inf


# ---------------------------------------------------------------------------- construction
@pytest.mark.parametrize(
    ("weights", "lower", "upper", "message"),
    [
        ((1.0,), (0.0, 0.0), (1.0, 1.0), "weights, safe_lower and safe_upper need the same"),
        ((1.0, 1.0), (0.0,), (1.0, 1.0), "weights, safe_lower and safe_upper need the same"),
        ((), (), (), "weights, safe_lower and safe_upper need the same non-zero length"),
        ((1.0,), (1.0,), (1.0,), "every safe_lower must be below its safe_upper"),
        ((0.0, 1.0), (0.0, 2.0), (1.0, 1.0), "every safe_lower must be below its safe_upper"),
        ((math.nan,), (0.0,), (1.0,), r"risk weights must be finite and >= 0, got \(nan,\)"),
        ((INF,), (0.0,), (1.0,), r"risk weights must be finite and >= 0, got \(inf,\)"),
    ],
)
def test_construction_refuses_with_its_message(weights, lower, upper, message: str) -> None:
    """Kills: the length check's ``or`` made ``and`` (a length mismatch or no column at all
    accepted), its message and the interval check's message replaced (``None``, ``XX..XX``,
    upper case)."""
    with pytest.raises(ConfigError, match=f"^{message}"):
        RiskFunction(weights, lower, upper)


def test_fields_are_stored_as_tuples_of_floats() -> None:
    """Kills: the normalised ``weights``/``safe_lower``/``safe_upper`` stored under another
    name (the caller's list or array kept): the function is a frozen, hashable value and two
    built from the same numbers are equal."""
    j = RiskFunction([1, 0], np.array([0, -INF]), [2, INF])  # type: ignore[arg-type]
    for field, expected in (
        (j.weights, (1.0, 0.0)),
        (j.safe_lower, (0.0, -INF)),
        (j.safe_upper, (2.0, INF)),
    ):
        assert type(field) is tuple and field == expected
        assert all(type(v) is float for v in field)
    same = RiskFunction((1.0, 0.0), (0.0, -INF), (2.0, INF))
    assert j == same and hash(j) == hash(same) and j.dim == 2


# ---------------------------------------------------------------------------- J itself
def test_one_weighted_column() -> None:
    """Kills: the no-weight shortcut taken for one weighted column (``size == 0`` to ``== 1``),
    the column run read past its single index (``idx[1]``)."""
    j = RiskFunction((1.0,), (0.0,), (2.0,))
    np.testing.assert_allclose(j(np.array([[0.5], [1.0], [1.9]])), [2.0, 1.0, 10.0])
    np.testing.assert_array_equal(j(np.array([[0.0], [2.5], [-1.0]])), [INF, INF, INF])


def test_weighted_columns_that_are_not_adjacent_or_not_last() -> None:
    """Kills: the weighted columns read as one run from the first (``and`` to ``or``), up to
    the last column (``slice(i, None)``) or to a shifted end; a zero-weight column counted
    (``w > 0`` to ``>= 0``) although the module says its term is 0 whatever its bounds."""
    gaps = RiskFunction((1.0, 0.0, 2.0), (0.0, 5.0, -1.0), (INF, 6.0, 1.0))
    x = np.array([[0.5, 100.0, 0.5], [4.0, 5.5, -0.8], [1.0, -3.0, 1.0]])
    # terms 1 / (x0 - 0) and 2 / min(x2 + 1, 1 - x2); column 1 carries no weight
    np.testing.assert_allclose(gaps(x), [4.0, 10.0, INF])
    run = RiskFunction((1.0, 2.0, 0.0), (0.0, -1.0, 5.0), (INF, 1.0, 6.0))
    np.testing.assert_allclose(run(np.array([[0.5, 0.5, 100.0], [4.0, 0.0, 0.0]])), [4.0, 2.0])
    tail = RiskFunction((0.0, 1.0, 1.0, 0.0), (-1.0, 0.0, 0.0, -1.0), (1.0, 1.0, 4.0, 1.0))
    np.testing.assert_allclose(tail(np.array([[9.0, 0.5, 1.0, 9.0]])), [2.0])


def test_no_weighted_column_is_zero_risk_over_any_batch_shape() -> None:
    """Kills: the zero result shaped from the wrong axes (``shape[:+1]``, ``shape[:-2]``,
    ``None``), the shortcut skipped (``size == 0`` to ``== 1``) and the empty index run
    (``and`` to ``or``) failing on construction."""
    j = RiskFunction((0.0, 0.0), (-1.0, -1.0), (1.0, 1.0))
    x = np.full((2, 3, 2), 5.0)  # past every boundary, but no column has weight
    out = j(x)
    assert out.shape == (2, 3)
    np.testing.assert_array_equal(out, np.zeros((2, 3)))


def test_on_a_boundary_the_risk_is_infinite_without_a_warning() -> None:
    """Kills: the division guarded by ``dist >= 0`` instead of ``> 0`` (in ``J`` and in the
    riskiest point), which divides by zero and warns on every state on a boundary."""
    j = RiskFunction((1.0, 0.5), (0.0, -1.0), (1.0, 1.0))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        np.testing.assert_array_equal(j(np.array([[0.0, 0.0], [0.5, 1.0]])), [INF, INF])
        point = j.riskiest_point(np.array([[0.0, -0.5]]), np.array([[0.5, 0.5]]))
    np.testing.assert_array_equal(point, [[0.0, 0.0]])


# ---------------------------------------------------------------------------- the paper's x^u
def test_from_unsafe_boundary_reads_each_column_s_kind() -> None:
    """Kills: the zero-weight test ``w == 0`` changed (a weighted column given no boundary, a
    zero-weight one given its ``x^u``)."""
    j = RiskFunction.from_unsafe_boundary((1.0, 0.0, 2.0), (2.0, 3.0, -1.0), (False, True, True))
    assert j.safe_lower == (2.0, -INF, -1.0)
    assert j.safe_upper == (INF, INF, 1.0)
    assert j.weights == (1.0, 0.0, 2.0)


def test_from_unsafe_boundary_refuses_a_boundary_of_another_length() -> None:
    """Kills: ``zip(..., strict=True)`` made lenient, which drops the extra boundary entries and
    returns a function over fewer columns than the boundary describes."""
    with pytest.raises(ValueError, match="zip"):
        RiskFunction.from_unsafe_boundary((1.0,), (1.0, 2.0), (True, True))
    with pytest.raises(ValueError, match="zip"):
        RiskFunction.from_unsafe_boundary((1.0,), (1.0,), (True, False))


def test_paper_takes_the_lane_width_and_car_length_it_is_given() -> None:
    """Kills: the ``lane_width`` or ``vehicle_length`` override ignored (``or True``) or read
    as ``None``."""
    j = RiskFunction.paper(lane_width=4.0, vehicle_length=5.0)
    assert (j.safe_lower[D_L], j.safe_upper[D_L]) == (-2.0, 2.0)
    assert (j.safe_lower[D_F], j.safe_upper[D_F]) == (5.0, INF)
    assert (j.safe_lower[THETA], j.safe_upper[THETA]) == (-math.pi / 2, math.pi / 2)
    default = RiskFunction.paper()
    assert default.safe_upper[D_L] == 1.75 and default.safe_lower[D_F] == 4.79


def test_paper_boundary_is_zero_one_sided_for_the_other_columns() -> None:
    """Kills: the paper's ``x^u = 0`` of the columns it gives no boundary changed (``0.0`` to
    ``1.0``): a weight on a station or speed makes it unsafe below 0."""
    j = RiskFunction.paper(weights=(1.0, 0.0, 0.5, 0.0, 0.2, 0.4, 0.4))
    assert j.safe_lower[:4] == (0.0, -INF, 0.0, -INF)
    assert j.safe_upper[:4] == (INF, INF, INF, INF)
    x = np.array([0.5, 0.0, 0.25, 0.0, 0.0, 0.0, 50.0])
    assert j(x) == pytest.approx(2.0)  # 0.5 / 0.25 and 1 / 0.5 beat 0.4 / 1.75


# ---------------------------------------------------------------------------- riskiest point
def test_riskiest_point_of_one_weighted_column() -> None:
    """Kills: the midpoint returned for a single weighted column (``size == 0`` to ``== 1``),
    the distance of the lower end to the upper boundary taken as ``hi + x``."""
    j = RiskFunction((1.0,), (0.0,), (2.0,))
    np.testing.assert_array_equal(j.riskiest_point(np.array([[0.2]]), np.array([[1.5]])), [[0.2]])
    np.testing.assert_array_equal(j.riskiest_point(np.array([[0.6]]), np.array([[1.9]])), [[1.9]])
    # an interval well off centre: the end at -0.5 is 1.5 from the upper boundary, -1 is 2 away
    lop = RiskFunction((1.0,), (-10.0,), (1.0,))
    np.testing.assert_array_equal(
        lop.riskiest_point(np.array([[-1.0]]), np.array([[-0.5]])), [[-0.5]]
    )


def test_riskiest_point_moves_the_column_that_reaches_its_boundary() -> None:
    """Kills: the guard ``where=dist > 0`` dropped, so that a box reaching past a boundary gives
    a negative term and the point moves another column instead of the one whose risk is
    infinite."""
    j = RiskFunction((1.0, 1.0), (0.0, 0.0), (10.0, 10.0))
    point = j.riskiest_point(np.array([[-1.0, 4.0]]), np.array([[5.0, 7.0]]))
    np.testing.assert_array_equal(point, [[-1.0, 5.5]])
    assert j(point)[0] == INF


def test_riskiest_point_clips_the_centre_into_the_box() -> None:
    """Kills: the centre clipped on one side only (``None`` for the lower or upper corner)."""
    j = RiskFunction((1.0, 0.0, 0.0), (0.0, -INF, -INF), (INF, INF, INF))
    point = j.riskiest_point(
        np.array([[1.0, 0.0, 0.0]]), np.array([[2.0, 1.0, 1.0]]), centre=np.array([1.5, -5.0, 5.0])
    )
    np.testing.assert_array_equal(point, [[1.0, 0.0, 1.0]])


def test_riskiest_point_over_a_two_level_batch() -> None:
    """Kills: the picked column and its end read along axis 1 instead of the last axis
    (``argmax``, ``take_along_axis``, ``put_along_axis``), which only coincide for ``(B, D)``."""
    j = RiskFunction((1.0, 1.0), (0.0, 0.0), (INF, INF))
    lower = np.array([[[1.0, 5.0], [5.0, 1.0], [2.0, 3.0]], [[3.0, 2.0], [7.0, 0.5], [0.2, 9.0]]])
    upper = lower + 1.0
    expected = np.array(
        [[[1.0, 5.5], [5.5, 1.0], [2.0, 3.5]], [[3.5, 2.0], [7.5, 0.5], [0.2, 9.5]]]
    )
    point = j.riskiest_point(lower, upper)
    np.testing.assert_array_equal(point, expected)
    flat = j.riskiest_point(lower.reshape(-1, 2), upper.reshape(-1, 2))
    np.testing.assert_array_equal(flat.reshape(point.shape), point)


boxes = st.lists(st.tuples(st.floats(-3.0, 3.0), st.floats(0.0, 3.0)), min_size=3, max_size=3).map(
    lambda cols: (np.array([c[0] for c in cols]), np.array([c[0] + c[1] for c in cols]))
)


@settings(max_examples=100, deadline=None)
@given(st.lists(boxes, min_size=4, max_size=4))
def test_riskiest_point_reaches_the_largest_risk_of_the_box(batch) -> None:
    """The point lies in the box and its ``J`` is the largest ``J`` of the box's corners (the
    maximum over the box, each term being largest at an end), for a ``(2, 2, 3)`` batch."""
    j = RiskFunction((0.5, 1.0, 0.0), (-2.0, -1.0, -INF), (2.0, INF, INF))
    lower = np.array([b[0] for b in batch]).reshape(2, 2, 3)
    upper = np.array([b[1] for b in batch]).reshape(2, 2, 3)
    point = j.riskiest_point(lower, upper)
    assert point.shape == lower.shape
    assert np.all(point >= lower) and np.all(point <= upper)
    for idx in itertools.product(range(2), range(2)):
        corners = np.array(
            [
                np.where(np.array(m, dtype=bool), upper[idx], lower[idx])
                for m in itertools.product((0, 1), repeat=3)
            ]
        )
        best = j(corners).max()
        assert j(point[idx]) == pytest.approx(best, rel=1e-12)


def test_last_axis_max_is_numpys_max_to_the_bit() -> None:
    """The column-wise maximum J uses for a few columns gives ``a.max(axis=-1)`` bit for bit,
    infinities, NaN and signed zeros included, for every shape (one state, no rows, many
    columns)."""
    from percorr.runtime.risk import _last_axis_max

    rng = np.random.default_rng(0)
    a = rng.normal(size=(4, 5, 3))
    a[0, 0, 1] = np.inf
    a[1, 1, :] = -0.0
    a[1, 2, 0], a[1, 2, 1] = 0.0, -0.0
    a[2, 2, 2] = np.nan
    for x in (a, a[0, 0], a[:0], rng.normal(size=(6, 12)), rng.normal(size=(6, 1)), a[..., :2]):
        got, want = _last_axis_max(x), np.asarray(x.max(axis=-1))
        assert got.shape == want.shape and got.tobytes() == want.tobytes()
