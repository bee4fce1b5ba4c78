"""The invariant set R, exactly, on small hand-built tables: the argument checks of
``GridInvariantSet`` and ``BoxInvariantSet`` and the messages a user reads, membership on the
closed boundary and for any leading shape, the bounding box, the interpolation stencils (off the
grid, in three dimensions), what ``check_invariant_set`` tells a corrector's author, and the
file (its folders, its canonical metadata, and the files it refuses, a pickle among them).

Every table value below is a binary fraction, so the interpolated values are exact.
"""

from __future__ import annotations

import math
import re
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from percorr.errors import ConfigError
from percorr.runtime.invariant import (
    BoxInvariantSet,
    GridInvariantSet,
    check_invariant_set,
    interpolate_grid,
    load_invariant_set,
    multilinear_stencil,
    save_invariant_set,
)
from percorr.types import D_F, D_L, P_E, P_F, STATE_DIM, THETA, V_E, V_F

INF = math.inf
W = 4.0  # vehicle length [m]
D_AXIS = np.array([-2.0, -1.0, 0.0, 1.0, 2.0])
T_AXIS = np.array([-0.5, -0.25, 0.0, 0.25, 0.5])
VE_AXIS = np.array([0.0, 10.0, 20.0])
VF_AXIS = np.array([0.0, 10.0, 20.0, 30.0])
GAP = np.array([[2.0, 1.0, 0.5, 0.5], [4.0, 3.0, 2.0, 1.0], [6.0, 5.0, 4.0, 3.0]])


def _args(**overrides: Any) -> dict[str, Any]:
    """Arguments of a valid set: every lateral node at 0.5 (inside, level 1.0), the gap table
    ``GAP`` (smallest 0.5 m), no margin."""
    args: dict[str, Any] = {
        "d_axis": D_AXIS,
        "theta_axis": T_AXIS,
        "lateral_value": np.full((5, 5), 0.5),
        "lateral_level": 1.0,
        "v_e_axis": VE_AXIS,
        "v_f_axis": VF_AXIS,
        "required_gap": GAP,
        "gap_margin": 0.0,
        "vehicle_length": W,
    }
    args.update(overrides)
    return args


def _grid(**overrides: Any) -> GridInvariantSet:
    return GridInvariantSet(**_args(**overrides))


def _state(v_e=10.0, v_f=10.0, theta=0.0, d_l=0.0, d_f=40.0) -> np.ndarray:
    x = np.zeros(STATE_DIM)
    x[[V_E, V_F, THETA, D_L, D_F]] = v_e, v_f, theta, d_l, d_f
    return x


# ---------------------------------------------------------------------------------- the axes
AXES = [("d_axis", "d"), ("theta_axis", "theta"), ("v_e_axis", "v_e"), ("v_f_axis", "v_f")]
NODES = "must be a finite 1-D array of >= 2 nodes"
UNIFORM = "must be uniform and increasing"
BAD_AXES = [
    ([0.0], NODES),  # one node
    ([[0.0, 10.0], [20.0, 30.0]], NODES),  # 2-D
    ([0.0, np.nan, 20.0], NODES),
    ([0.0, 10.0, INF], NODES),
    ([0.0, -10.0, -20.0], UNIFORM),  # uniform but decreasing
    ([0.0, 0.0, 0.0], UNIFORM),  # repeated nodes
    ([0.0, 10.0, 30.0], UNIFORM),
]


@pytest.mark.parametrize(("arg", "name"), AXES)
@pytest.mark.parametrize(("axis", "message"), BAD_AXES)
def test_every_axis_is_checked_and_named(arg: str, name: str, axis: list, message: str) -> None:
    """Fails if a clause of ``_uniform_axis``'s checks is dropped or its ``or`` becomes ``and``
    (one node, a 2-D axis, a decreasing or constant axis slip through, or fail later with a
    numpy error), or if an axis's name or the message changes."""
    with pytest.raises(
        ConfigError, match=f"^{re.escape(f'invariant set axis {name!r} {message}')}$"
    ):
        _grid(**{arg: np.array(axis)})


def test_two_node_axes_and_rounding_noise_are_accepted() -> None:
    """Fails if two nodes stop being enough (``size <= 2``, ``size < 3``) or the uniformity
    tolerance stops growing with the axis' magnitude (``1e-9 / max(...)``)."""
    two = np.array([0.0, 20.0])
    r = _grid(
        d_axis=np.array([-1.0, 1.0]),
        theta_axis=np.array([-0.5, 0.5]),
        lateral_value=np.full((2, 2), 0.5),
        v_e_axis=two,
        v_f_axis=two,
        required_gap=np.full((2, 2), 1.0),
    )
    assert r.contains(_state(d_f=W + 1.0))
    # steps of 1000 m with 1e-7 m of rounding noise: uniform to 1e-9 of the axis' size
    noisy = np.array([1000.0, 2000.0, 3000.0 + 1e-7, 4000.0])
    assert _grid(d_axis=noisy, lateral_value=np.full((4, 5), 0.5)).d_axis[2] == 3000.0 + 1e-7
    with pytest.raises(ConfigError, match=UNIFORM):
        _grid(d_axis=noisy + np.array([0.0, 0.0, 0.01, 0.0]), lateral_value=np.full((4, 5), 0.5))


# ------------------------------------------------------------------- tables, scalars, the lane
BAD_GRIDS = [
    ({"required_gap": GAP[:, :3]}, r"required_gap has shape (3, 3), axes need (3, 4)"),
    ({"lateral_value": np.full((5, 4), 0.5)}, r"lateral_value has shape (5, 4), axes need (5, 5)"),
    (
        {"lateral_value": np.where(np.eye(5) > 0, np.nan, 0.5)},
        "invariant set tables must be finite",
    ),
    ({"required_gap": np.where(GAP > 5.0, INF, GAP)}, "invariant set tables must be finite"),
    ({"v_e_axis": VE_AXIS + 5.0}, "speed axes must start at 0 m/s"),
    ({"v_f_axis": VF_AXIS + 5.0}, "speed axes must start at 0 m/s"),
    ({"lateral_level": -0.25}, "lateral_level must be a finite non-negative number, got -0.25"),
    ({"lateral_level": INF}, "lateral_level must be a finite non-negative number, got inf"),
    ({"gap_margin": -1.0}, "gap_margin must be a finite non-negative number, got -1.0"),
    ({"gap_margin": INF}, "gap_margin must be a finite non-negative number, got inf"),
    ({"vehicle_length": -1.0}, "vehicle_length must be a finite non-negative number, got -1.0"),
    ({"vehicle_length": math.nan}, "vehicle_length must be a finite non-negative number, got nan"),
    ({"required_gap": GAP - 1.0}, "required gaps must be >= 0 m (R must exclude collisions)"),
    ({"lane_width": 0.0}, "lane_width must be a positive number [m], got 0.0"),
    ({"lane_width": -3.5}, "lane_width must be a positive number [m], got -3.5"),
    ({"lane_width": INF}, "lane_width must be a positive number [m], got inf"),
    ({"lane_width": math.nan}, "lane_width must be a positive number [m], got nan"),
    ({"lane_width": 2.0}, "lateral_level 1.0 m would allow lane departure on a 2.0 m lane"),
]


@pytest.mark.parametrize(("overrides", "message"), BAD_GRIDS)
def test_bad_tables_scalars_and_lanes_are_refused(overrides: dict, message: str) -> None:
    """Fails if a check of ``GridInvariantSet.__init__`` is dropped or weakened (``and`` and
    ``or`` swapped: one non-finite table, one speed axis off 0, a negative or infinite scalar or
    lane width pass) or a message (the scalar's name, the shapes) changes."""
    with pytest.raises(ConfigError, match=f"^{re.escape(message)}$"):
        _grid(**overrides)


def test_zero_scalars_and_a_narrow_lane_are_accepted() -> None:
    """Fails if the scalars' bound ``>= 0`` or the lane's ``> 0`` moves (``> 1.0``)."""
    r = _grid(
        lateral_value=np.zeros((5, 5)),
        lateral_level=0.0,
        gap_margin=0.0,
        vehicle_length=0.0,
        lane_width=1.0,
    )
    assert r.lane_width == 1.0
    assert r.contains(_state(d_f=3.0))  # gap 3 m = the table's at (10, 10) m/s
    _grid(lateral_level=0.25, lane_width=0.75)


def test_integer_inputs_are_read_as_float64() -> None:
    """Fails if the axes, tables or box bounds are no longer converted to float64 (the arrays
    the set stores and writes to its file, and the box's repr)."""
    r = _grid(
        d_axis=[-2, -1, 0, 1, 2],
        theta_axis=[-1, 0, 1],
        lateral_value=np.zeros((5, 3), dtype=np.int64),
        v_e_axis=[0, 10, 20],
        v_f_axis=[0, 10, 20, 30],
        required_gap=np.ones((3, 4), dtype=np.int64),
    )
    arrays = r.to_arrays()
    for key in ("d_axis", "theta_axis", "lateral_value", "v_e_axis", "v_f_axis", "required_gap"):
        assert arrays[key].dtype == np.float64, key
    box = BoxInvariantSet([0, -1], [1, 2])
    assert box.lower.dtype == np.float64 and box.upper.dtype == np.float64
    assert repr(box) == "BoxInvariantSet(lower=[0.0, -1.0], upper=[1.0, 2.0])"


# -------------------------------------------------------------------------- membership
def test_the_set_is_closed_on_both_tables() -> None:
    """Fails if a state whose lateral value is exactly the level (``lat > -slack``) or whose gap
    is exactly the required one is left out of R."""
    lateral = np.full((5, 5), 0.5)
    lateral[3, 1] = 1.0  # = the level, at d = 1, theta = -0.25
    r = _grid(lateral_value=lateral)
    x = np.stack(
        [
            _state(d_l=1.0, theta=-0.25),  # on the lateral boundary
            _state(v_e=10.0, v_f=20.0, d_f=W + 2.0),  # on the gap boundary (g = 2 m)
            _state(v_e=10.0, v_f=20.0, d_f=W + 1.75),
        ]
    )
    lat, gap = r.margins(x)
    np.testing.assert_array_equal(lat, [0.0, 0.5, 0.5])
    np.testing.assert_array_equal(gap, [40.0 - W - GAP[1, 1], 0.0, -0.25])
    np.testing.assert_array_equal(r.contains(x), [True, True, False])


def test_margins_are_float_and_minus_inf_off_the_grids_without_warnings() -> None:
    """Fails if NaN margins are no longer read as ``-inf`` (``np.where(None, ...)``, ``+inf``,
    which would put a state with an unbounded gap and an out-of-table speed into R), if the
    margins become an object array, or if ``inf - inf`` warns (``errstate(invalid=None)``)."""
    r = _grid()
    x = np.stack(
        [
            _state(v_e=25.0, d_f=INF),  # off the speed table, and inf - inf in the gap
            _state(d_l=np.nan),
            _state(v_f=-1.0),
            _state(),
        ]
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        lat, gap = r.margins(x)
        inside = r.contains(x)
    assert lat.dtype == np.float64 and gap.dtype == np.float64
    np.testing.assert_array_equal(lat, [0.5, -INF, 0.5, 0.5])
    np.testing.assert_array_equal(gap, [-INF, 40.0 - W - 3.0, -INF, 40.0 - W - 3.0])
    np.testing.assert_array_equal(inside, [False, False, False, True])


def test_margins_take_one_state_and_name_the_layout_when_the_width_is_wrong() -> None:
    """Fails if ``margins`` checks ``x.shape[+1]`` (a single ``(S,)`` state, which ``contains``
    and the reshape take, breaks) or the message's list of columns changes."""
    r = _grid()
    lat, gap = r.margins(_state(d_l=1.0, d_f=W + 10.0))
    np.testing.assert_array_equal(lat, [0.5])
    np.testing.assert_array_equal(gap, [7.0])
    msg = "this R reads states of 7 columns (p_E, p_F, v_E, v_F, theta, d_L, d_F), got shape (2, 5)"
    with pytest.raises(ConfigError, match=re.escape(msg)):
        r.contains(np.zeros((2, 5)))


# ------------------------------------------------------------------------ the bounding box
def test_bounding_box_of_an_interior_lateral_set() -> None:
    """The lateral part of R lies in the nodes (d, theta) = (0, -0.25), (0, 0) and (1, 0) (the
    last exactly at the level), so the box is those nodes grown by one step, clipped to the
    grid. Fails if a node at the level is left out (``<``), a step is mis-computed (``[2]``,
    ``- a[1]``) or added with the wrong sign, or a clip uses ``a[1]``/``a[-2]``; and if the free
    columns' lower bound or the speeds' bounds change."""
    lateral = np.full((5, 5), 2.0)
    lateral[2, 1] = lateral[2, 2] = 0.5
    lateral[3, 2] = 1.0
    lo, hi = _grid(lateral_value=lateral).bounding_box()
    expected_lo = [-INF, -INF, 0.0, 0.0, -0.5, -1.0, W + 0.5]
    expected_hi = [INF, INF, 20.0, 30.0, 0.25, 2.0, INF]
    np.testing.assert_array_equal(lo, expected_lo)
    np.testing.assert_array_equal(hi, expected_hi)


def test_bounding_box_of_a_set_filling_the_grid_includes_the_margin() -> None:
    """When the lateral part fills the grid the box is the grid (fails on clips at ``a[1]`` or
    ``a[-2]``), and its gap bound is ``W + min g + gap_margin`` (fails on ``- gap_margin``)."""
    lo, hi = _grid(gap_margin=0.25).bounding_box()
    np.testing.assert_array_equal(
        lo[[P_E, P_F, V_E, V_F, THETA, D_L]], [-INF, -INF, 0, 0, -0.5, -2]
    )
    np.testing.assert_array_equal(hi[[P_E, P_F, V_E, V_F, THETA, D_L]], [INF, INF, 20, 30, 0.5, 2])
    assert lo[D_F] == W + 0.5 + 0.25 and hi[D_F] == INF
    # no lateral node inside: the lateral columns stay free
    lo, hi = _grid(lateral_value=np.full((5, 5), 2.0)).bounding_box()
    assert lo[D_L] == -INF and hi[THETA] == INF


def test_repr_names_the_tables_and_the_speed_bounds() -> None:
    """Fails if the repr shows another speed node than the last of each axis."""
    r = _grid(gap_margin=0.25)
    assert repr(r) == (
        "GridInvariantSet(lateral (5, 5) <= 1.0 m, gap table (3, 4) + 0.25 m, "
        "v_E <= 20.0, v_F <= 30.0 m/s)"
    )


# ---------------------------------------------------------------------------- interpolation
def test_stencils_off_the_grid_are_the_nearest_node() -> None:
    """``points off the grid get the stencil of the nearest cell, clipped``: fails if the
    fractions are no longer clipped to ``[0, 1]`` (extrapolation), or if one non-finite point
    marks every point off the grid (``np.all(..., axis=None)``)."""
    axes = [np.array([0.0, 1.0, 2.0])]
    idx, wgt, inside = multilinear_stencil(np.array([[-0.5], [2.5], [1.25], [INF], [0.5]]), axes)
    np.testing.assert_array_equal(idx, [[0, 1], [1, 2], [1, 2], [1, 2], [0, 1]])
    np.testing.assert_array_equal(wgt, [[1, 0], [0, 1], [0.75, 0.25], [0, 1], [0.5, 0.5]])
    np.testing.assert_array_equal(inside, [False, False, True, False, True])
    values, on_grid = interpolate_grid(np.array([1.0, 3.0, 7.0]), axes, np.array([[-1.0], [3.0]]))
    np.testing.assert_array_equal(values, [1.0, 7.0])
    np.testing.assert_array_equal(on_grid, [False, False])


def test_trilinear_interpolation_is_exact() -> None:
    """A trilinear function is reproduced exactly from its 2^3 = 8 corners (fails if the
    stencil has ``2 * k`` = 6 corners)."""
    axes = [np.array([0.0, 1.0, 2.0]), np.array([0.0, 0.5]), np.array([-1.0, 0.0, 1.0, 2.0])]
    grid = np.meshgrid(*axes, indexing="ij")

    def f(a, b, c):
        return 1.0 + a + 2.0 * b - 3.0 * c + a * b * c

    table = f(*grid)
    pts = np.array([[0.5, 0.25, 0.5], [1.75, 0.125, -0.75], [2.0, 0.5, 2.0]])
    idx, wgt, inside = multilinear_stencil(pts, axes)
    assert idx.shape == wgt.shape == (3, 8)
    np.testing.assert_array_equal(wgt.sum(axis=1), [1.0, 1.0, 1.0])
    values, on_grid = interpolate_grid(table, axes, pts)
    np.testing.assert_array_equal(values, f(pts[:, 0], pts[:, 1], pts[:, 2]))
    assert on_grid.all() and inside.all()


def test_two_axis_interpolation_is_the_stencils_to_the_bit() -> None:
    """The two-axis path of ``interpolate_grid`` (no stencil arrays) gives the general
    stencil's values and on-grid flags bit for bit, on and off the shipped R's grids, at its
    nodes and edges, with NaN and infinite coordinates (fails on any change of index
    arithmetic, weight product or summation order)."""
    from percorr.runtime.invariant import load_invariant_set

    r = load_invariant_set()
    rng = np.random.default_rng(3)
    for table, axes in (
        (r.lateral_value, (r.d_axis, r.theta_axis)),
        (r.required_gap_table, (r.v_e_axis, r.v_f_axis)),
    ):
        lo = np.array([a[0] for a in axes])
        span = np.array([a[-1] for a in axes]) - lo
        pts = lo + rng.uniform(-0.2, 1.2, (20_000, 2)) * span
        pts[:500, 0] = axes[0][rng.integers(0, len(axes[0]), 500)]  # nodes, both ends included
        pts[500:1000, 1] = axes[1][rng.integers(0, len(axes[1]), 500)]
        pts[::97, 0], pts[::101, 1], pts[::103, 0] = np.nan, INF, -INF
        safe = np.where(np.isfinite(pts), pts, 0.0)
        idx, wgt, inside = multilinear_stencil(safe, axes)
        expect = np.sum(table.ravel()[idx] * wgt, axis=1)
        values, on_grid = interpolate_grid(table, axes, pts)
        np.testing.assert_array_equal(values.view(np.int64), expect.view(np.int64))
        np.testing.assert_array_equal(on_grid, inside & np.isfinite(pts).all(axis=1))
        assert 0 < on_grid.sum() < len(pts)


# ------------------------------------------------------------------------------ the box
BAD_BOXES = [
    ([0.0, 0.0], [1.0, 1.0, 1.0], r"box bounds must be 1-D and of equal length, got (2,), (3,)"),
    ([[0.0, 0.0]], [[1.0, 1.0]], r"box bounds must be 1-D and of equal length, got (1, 2), (1, 2)"),
    ([], [], r"box bounds must be 1-D and of equal length, got (0,), (0,)"),
    ([0.0, 2.0], [1.0, 1.0], "box bounds must satisfy lower <= upper (no NaN)"),
    ([0.0, np.nan], [1.0, 1.0], "box bounds must satisfy lower <= upper (no NaN)"),
    ([0.0, 0.0], [np.nan, 1.0], "box bounds must satisfy lower <= upper (no NaN)"),
]


@pytest.mark.parametrize(("lower", "upper", "message"), BAD_BOXES)
def test_bad_box_bounds_are_refused(lower: list, upper: list, message: str) -> None:
    """Fails if a check of ``BoxInvariantSet.__init__`` is dropped or an ``or`` becomes ``and``
    (unequal lengths, 2-D bounds, an empty box, ``lower > upper``, NaN in one bound), or a
    message changes."""
    with pytest.raises(ConfigError, match=f"^{re.escape(message)}$"):
        BoxInvariantSet(lower, upper)


def test_box_is_closed_takes_any_leading_shape_and_may_be_flat() -> None:
    """Fails if the box becomes open at either bound, if ``lower == upper`` or one column is
    refused (``lo >= hi``, ``size == 1``), or if ``contains`` reads ``shape[+1]`` /
    ``axis=+1`` (a single state and ``(A, B, S)`` states break)."""
    box = BoxInvariantSet([0.0, -1.0], [1.0, 1.0])
    x = np.array([[0.0, -1.0], [1.0, 1.0], [0.5, 1.5], [-0.5, 0.0]])
    np.testing.assert_array_equal(box.contains(x), [True, True, False, False])
    single = box.contains(np.array([1.0, -1.0]))
    assert single.shape == () and bool(single)
    np.testing.assert_array_equal(
        box.contains(np.stack([x[:2], x[2:], x[1:3]])), [[1, 1], [0, 0], [1, 0]]
    )
    flat = BoxInvariantSet([0.0, 2.0], [0.0, 2.0])  # a point
    np.testing.assert_array_equal(flat.contains(np.array([[0.0, 2.0], [0.0, 2.5]])), [True, False])
    one = BoxInvariantSet([0.5], [1.5])
    np.testing.assert_array_equal(one.contains(np.array([[1.0], [2.0]])), [True, False])


# ---------------------------------------------------------------- what the correctors check
NAMES = ("a", "b", "c")


class _NoContains:
    pass


class _WrappedBox:
    """A user's wrapper around a 2-column box, without ``state_names``."""

    def __init__(self) -> None:
        self.box = BoxInvariantSet([0.0, 0.0], [1.0, 1.0])

    def contains(self, x: np.ndarray) -> np.ndarray:
        return self.box.contains(x)


class _Broken:
    def contains(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(x[:, 9] > 0)


def _index_error() -> str:
    try:
        np.zeros((2, 3))[:, 9]
    except IndexError as exc:
        return str(exc)
    raise AssertionError("no IndexError")


CHECKS = [
    (
        _NoContains(),
        "the invariant set _NoContains has no contains(x) method "
        "(R must map (N, S) states to (N,) bool)",
    ),
    (
        BoxInvariantSet([0.0] * 3, [1.0] * 3, state_names=("a", "c", "b")),
        "the invariant set reads the state columns ['a', 'c', 'b'], the corrector's state is "
        "['a', 'b', 'c']: build R over the same layout (state_names=) or pass "
        "state_names= to the corrector",
    ),
    (
        BoxInvariantSet([0.0, 0.0], [1.0, 1.0]),
        "the box R has 2 columns, the state has 3 (a, b, c): give BoxInvariantSet one bound per "
        "state column (-inf/inf for the free ones)",
    ),
    (
        _WrappedBox(),
        "the invariant set does not take states (a, b, c): the box R bounds 2 state columns, "
        "got states of shape (2, 3)",
    ),
    (
        _Broken(),
        f"the invariant set fails on (N, 3) states of the columns (a, b, c): IndexError: "
        f"{_index_error()}. R must be built over the full state the corrector uses (pass "
        "state_names= to the corrector if your state has other columns)",
    ),
]


@pytest.mark.parametrize(("invariant_set", "message"), CHECKS)
def test_check_invariant_set_says_what_is_wrong(invariant_set: object, message: str) -> None:
    """Fails if any of ``check_invariant_set``'s messages changes: the class's name, the column
    lists, the exception's type and text, or the advice that ends each message."""
    with pytest.raises(ConfigError) as info:
        check_invariant_set(invariant_set, NAMES)
    assert str(info.value) == message


# ------------------------------------------------------------------------------- files
def test_save_creates_the_folders_and_writes_canonical_metadata(tmp_path: Path) -> None:
    """Fails if ``save_invariant_set`` no longer creates missing parent folders
    (``parents=False``) or the metadata JSON no longer has sorted keys (two equal sets would
    write different files, and the loaded metadata's key order would follow the writer's)."""
    r = _grid(metadata={"b": {"d": 3, "c": 2}, "a": 1})
    path = save_invariant_set(r, tmp_path / "new" / "deeper" / "r.npz")
    assert path == tmp_path / "new" / "deeper" / "r.npz" and path.is_file()
    assert str(r.to_arrays()["metadata"]) == '{"a": 1, "b": {"c": 2, "d": 3}}'
    back = load_invariant_set(path)
    assert list(back.metadata) == ["a", "b"] and list(back.metadata["b"]) == ["c", "d"]


def _write(path: Path, **changes: Any) -> Path:
    arrays: dict[str, Any] = dict(_grid().to_arrays())
    for key, value in changes.items():
        if value is None:
            del arrays[key]
        else:
            arrays[key] = value
    np.savez(path, **arrays)
    return path


class _Payload:
    """Unpickling this object calls ``open(marker, "w")``: it creates the marker file."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[object, tuple[str, str]]:
        return (open, (str(self.marker), "w"))


def test_bad_files_are_refused_with_the_reason(tmp_path: Path) -> None:
    """Fails if the message lists the missing keys otherwise, loses the exception's type or a
    reason (metadata not an object, a malformed layout), or if the file is read with
    ``allow_pickle=True`` (a pickled array would run code: here it would create ``marker``)."""
    p = _write(tmp_path / "missing.npz", required_gap=None, metadata=None)
    with pytest.raises(ConfigError, match=re.escape("(missing required_gap, metadata)")):
        load_invariant_set(p)
    p = _write(tmp_path / "list.npz", metadata=np.array("[1, 2]"))
    with pytest.raises(ConfigError, match=re.escape("list.npz: invariant set metadata must be a")):
        load_invariant_set(p)
    p = _write(tmp_path / "layout.npz", state_names=np.array("[not json"))
    with pytest.raises(ConfigError, match=re.escape("layout.npz: malformed invariant set layout")):
        load_invariant_set(p)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip file at all")
    with pytest.raises(ConfigError, match=re.escape("cannot read invariant set (ValueError: ")):
        load_invariant_set(garbage)
    marker = tmp_path / "marker"
    p = _write(tmp_path / "evil.npz", metadata=np.array([_Payload(marker)], dtype=object))
    with pytest.raises(ConfigError, match=re.escape("evil.npz: cannot read invariant set (Val")):
        load_invariant_set(p)
    assert not marker.exists()
