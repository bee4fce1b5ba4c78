"""The invariant set ``R`` as the corrector sees it: anything with a batched ``contains``.

:class:`InvariantSet` is the protocol, :class:`BoxInvariantSet` a box, and
:class:`GridInvariantSet` the ACC system's set computed by
:mod:`percorr.experiment.invariant_set` (see there for how it is computed and checked), with its
file format. All of it is numpy only, so a deployed corrector loads and uses the project's R
without the simulator.

``GridInvariantSet`` reads the state columns ``(v_E, v_F, theta, d_L, d_F)`` of the state, by
name: by default of percorr's ``x = (p_E, p_F, v_E, v_F, theta, d_L, d_F)`` (``state_names=``
gives another layout holding those five columns); the other columns are free. A state is in R
when its lateral value (interpolated on a ``(d_L, theta)`` table) is at most ``lateral_level``
and its bumper gap ``d_F - W`` is at least the required gap (interpolated on a ``(v_E, v_F)``
table) plus ``gap_margin``.

:func:`check_invariant_set` is what the correctors run when they are built: ``R`` must take
``(N, S)`` states of their layout and answer ``(N,)`` booleans.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from importlib import resources
from pathlib import Path
from typing import Any, Final, Protocol, runtime_checkable

import numpy as np

from percorr.errors import ConfigError
from percorr.types import (
    D_F,
    D_L,
    LANE_WIDTH,
    STATE_NAMES,
    THETA,
    V_E,
    V_F,
    BoolArray,
    FloatArray,
    IntArray,
)

__all__ = [
    "DEFAULT_INVARIANT_PATH",
    "FORMAT_VERSION",
    "BoxInvariantSet",
    "GridInvariantSet",
    "InvariantSet",
    "check_invariant_set",
    "interpolate_grid",
    "load_invariant_set",
    "multilinear_stencil",
    "save_invariant_set",
]

FORMAT_VERSION: Final = 1
DEFAULT_INVARIANT_PATH: Final = "data/invariant/invariant_set.npz"  # inside the package


# ---------------------------------------------------------------------------------------------
# interpolation on uniform grids
# ---------------------------------------------------------------------------------------------
def multilinear_stencil(
    points: FloatArray, axes: Sequence[FloatArray]
) -> tuple[IntArray, FloatArray, BoolArray]:
    """Multilinear interpolation stencils on a uniform grid.

    ``points (M, k)`` -> flat node indices ``(M, 2^k)``, weights ``(M, 2^k)`` and ``inside
    (M,) bool`` (points off the grid get the stencil of the nearest cell, clipped).
    """
    m, k = points.shape
    shape = [len(a) for a in axes]
    inside = np.ones(m, dtype=bool)
    base: list[IntArray] = []
    frac: list[FloatArray] = []
    for j, a in enumerate(axes):
        h = (a[-1] - a[0]) / (len(a) - 1)
        r = (points[:, j] - a[0]) / h
        inside &= (r >= -1e-9) & (r <= len(a) - 1 + 1e-9)
        i = np.clip(np.floor(r), 0, len(a) - 2).astype(np.int64)
        base.append(i)
        frac.append(np.clip(r - i, 0.0, 1.0))
    idx = np.zeros((m, 2**k), dtype=np.int64)
    wgt = np.ones((m, 2**k))
    for corner in range(2**k):
        flat = np.zeros(m, dtype=np.int64)
        for j in range(k):
            bit = (corner >> j) & 1
            flat = flat * shape[j] + base[j] + bit
            wgt[:, corner] *= frac[j] if bit else 1.0 - frac[j]
        idx[:, corner] = flat
    return idx, wgt, np.asarray(inside & np.all(np.isfinite(points), axis=1))


def interpolate_grid(
    table: FloatArray, axes: Sequence[FloatArray], points: FloatArray
) -> tuple[FloatArray, BoolArray]:
    """Multilinear value of ``table`` at ``points (M, k)`` and whether each point is on the grid."""
    finite = np.isfinite(points)
    safe = np.where(finite, points, 0.0)
    if len(axes) == 2:
        values, inside = _bilinear(table, axes, safe)
        return values, inside & finite.all(axis=1)
    idx, wgt, inside = multilinear_stencil(safe, axes)
    values = np.sum(table.ravel()[idx] * wgt, axis=1)
    return values, inside & finite.all(axis=1)


def _bilinear(
    table: FloatArray, axes: Sequence[FloatArray], points: FloatArray
) -> tuple[FloatArray, BoolArray]:
    """:func:`interpolate_grid` for two axes and finite points, without the ``(M, 4)`` stencil
    arrays: the same index arithmetic and the same products, summed in the same corner order, so
    the values are :func:`multilinear_stencil`'s to the bit (tested)."""
    a0, a1 = axes
    r0 = (points[:, 0] - a0[0]) / ((a0[-1] - a0[0]) / (len(a0) - 1))
    r1 = (points[:, 1] - a1[0]) / ((a1[-1] - a1[0]) / (len(a1) - 1))
    inside = (r0 >= -1e-9) & (r0 <= len(a0) - 1 + 1e-9) & (r1 >= -1e-9) & (r1 <= len(a1) - 1 + 1e-9)
    i0 = np.clip(np.floor(r0), 0, len(a0) - 2).astype(np.int64)
    i1 = np.clip(np.floor(r1), 0, len(a1) - 2).astype(np.int64)
    f0 = np.clip(r0 - i0, 0.0, 1.0)
    f1 = np.clip(r1 - i1, 0.0, 1.0)
    g0, g1 = 1.0 - f0, 1.0 - f1
    flat = table.ravel()
    n1 = len(a1)
    k = i0 * n1 + i1  # corner (0, 0); (1, 0) is k + n1, (0, 1) is k + 1
    values = flat[k] * (g0 * g1)
    values += flat[k + n1] * (f0 * g1)
    values += flat[k + 1] * (g0 * f1)
    values += flat[k + n1 + 1] * (f0 * f1)
    return values, inside


def _uniform_axis(a: FloatArray, name: str) -> FloatArray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 1 or a.size < 2 or not np.all(np.isfinite(a)):
        raise ConfigError(f"invariant set axis {name!r} must be a finite 1-D array of >= 2 nodes")
    steps = np.diff(a)
    if np.any(steps <= 0.0) or np.ptp(steps) > 1e-9 * max(1.0, float(np.abs(a).max())):
        raise ConfigError(f"invariant set axis {name!r} must be uniform and increasing")
    return a


# ---------------------------------------------------------------------------------------------
# the protocol and a box
# ---------------------------------------------------------------------------------------------
@runtime_checkable
class InvariantSet(Protocol):
    """A (control) invariant set ``R`` inside the safe states.

    ``contains(x)`` takes ``(N, S) float64`` states (S = 7 for the ACC layout of
    :mod:`percorr.types`, else the corrector's ``state_names``) and returns ``(N,) bool``. A set
    may also name its columns in a ``state_names`` attribute; the correctors then check them
    against their own layout.
    """

    def contains(self, x: FloatArray) -> BoolArray: ...


class BoxInvariantSet:
    """``R = {x : lower <= x <= upper}`` (closed box; ``+-inf`` leaves a column free).

    Args:
        lower: ``(S,)`` lower bounds over the **full** state (one per state column, not only
            the contract's columns).
        upper: ``(S,)`` upper bounds, likewise.
        state_names: optional names of the ``S`` columns, checked against a corrector's layout.
    """

    def __init__(
        self,
        lower: Sequence[float] | FloatArray,
        upper: Sequence[float] | FloatArray,
        state_names: Sequence[str] | None = None,
    ):
        lo = np.asarray(lower, dtype=np.float64)
        hi = np.asarray(upper, dtype=np.float64)
        if lo.ndim != 1 or lo.shape != hi.shape or lo.size == 0:
            raise ConfigError(
                f"box bounds must be 1-D and of equal length, got {lo.shape}, {hi.shape}"
            )
        if np.any(np.isnan(lo)) or np.any(np.isnan(hi)) or np.any(lo > hi):
            raise ConfigError("box bounds must satisfy lower <= upper (no NaN)")
        if state_names is not None and len(tuple(state_names)) != lo.size:
            raise ConfigError(
                f"{len(tuple(state_names))} state names for a box of {lo.size} columns"
            )
        self.lower = lo
        self.upper = hi
        self.state_names = None if state_names is None else tuple(state_names)

    @property
    def dim(self) -> int:
        """``S``, the number of state columns the box bounds."""
        return int(self.lower.size)

    def contains(self, x: FloatArray) -> BoolArray:
        """``(N, S) -> (N,) bool`` (any leading shape works)."""
        x = np.asarray(x, dtype=np.float64)
        if x.shape[-1] != self.lower.size:
            raise ConfigError(
                f"the box R bounds {self.lower.size} state columns, got states of shape {x.shape}"
            )
        return np.asarray(((x >= self.lower) & (x <= self.upper)).all(axis=-1))

    def __repr__(self) -> str:
        return f"BoxInvariantSet(lower={self.lower.tolist()}, upper={self.upper.tolist()})"


def check_invariant_set(invariant_set: object, state_names: Sequence[str]) -> None:
    """Raise :class:`ConfigError` unless ``invariant_set`` takes ``(N, S)`` states of the
    layout ``state_names`` and answers ``(N,)`` booleans (what the correctors need).

    Checked: a ``contains`` method; the set's own ``state_names`` (if it has them) equal to the
    layout; a box of ``S`` columns; and a trial call on two states of zeros.
    """
    names = tuple(state_names)
    s = len(names)
    if not callable(getattr(invariant_set, "contains", None)):
        raise ConfigError(
            f"the invariant set {type(invariant_set).__name__} has no contains(x) method "
            "(R must map (N, S) states to (N,) bool)"
        )
    own = getattr(invariant_set, "state_names", None)
    if own is not None and tuple(own) != names:
        raise ConfigError(
            f"the invariant set reads the state columns {list(own)}, the corrector's state is "
            f"{list(names)}: build R over the same layout (state_names=) or pass "
            "state_names= to the corrector"
        )
    if isinstance(invariant_set, BoxInvariantSet) and invariant_set.dim != s:
        raise ConfigError(
            f"the box R has {invariant_set.dim} columns, the state has {s} ({', '.join(names)}): "
            "give BoxInvariantSet one bound per state column (-inf/inf for the free ones)"
        )
    try:
        out = np.asarray(invariant_set.contains(np.zeros((2, s))))  # type: ignore[attr-defined]
    except ConfigError as exc:
        raise ConfigError(
            f"the invariant set does not take states ({', '.join(names)}): {exc}"
        ) from None
    except (ValueError, IndexError, TypeError) as exc:
        raise ConfigError(
            f"the invariant set fails on (N, {s}) states of the columns ({', '.join(names)}): "
            f"{type(exc).__name__}: {exc}. R must be built over the full state the corrector "
            "uses (pass state_names= to the corrector if your state has other columns)"
        ) from None
    if out.shape != (2,) or out.dtype != np.bool_:
        raise ConfigError(
            f"the invariant set's contains() must return (N,) bool, got {out.dtype} of shape "
            f"{out.shape} for N = 2"
        )


# ---------------------------------------------------------------------------------------------
# the set
# ---------------------------------------------------------------------------------------------
class GridInvariantSet:
    """``R`` as two interpolated tables (pure numpy; an :class:`InvariantSet`).

    Parameters
    ----------
    d_axis, theta_axis:
        uniform lateral grid axes ``(nd,)`` [m] and ``(nt,)`` [rad].
    lateral_value:
        ``(nd, nt)`` worst future lateral value [m] (see the module docstring).
    lateral_level:
        ``d_lim`` [m]: ``R_lat = {V_lat <= lateral_level}``.
    v_e_axis, v_f_axis:
        uniform speed axes ``(ne,)``, ``(nf,)`` [m/s] starting at 0; their last nodes bound
        ``v_E`` and ``v_F`` in ``R``.
    required_gap:
        ``(ne, nf)`` smallest bumper gap [m] of ``R_long`` at the nodes.
    gap_margin:
        [m] extra gap added to the interpolated table (0 for the computed set; a larger value
        makes ``R`` more cautious but is no longer what the checks measured).
    vehicle_length:
        ``W`` [m]: bumper gap = ``d_F - W``.
    metadata:
        JSON-serialisable description (configuration, computation statistics, checks).
    state_names:
        the layout of the states ``contains`` takes (default: percorr's ACC state); it must
        hold the columns ``v_E, v_F, theta, d_L, d_F``.
    lane_width:
        ``L`` [m] of the system (default: the ACC's 3.5 m); ``lateral_level`` must lie below
        ``L / 2``.
    """

    READS: Final = ("v_E", "v_F", "theta", "d_L", "d_F")
    columns: Final = (V_E, V_F, THETA, D_L, D_F)  # positions of READS in the ACC layout

    def __init__(
        self,
        d_axis: FloatArray,
        theta_axis: FloatArray,
        lateral_value: FloatArray,
        lateral_level: float,
        v_e_axis: FloatArray,
        v_f_axis: FloatArray,
        required_gap: FloatArray,
        gap_margin: float,
        vehicle_length: float,
        metadata: dict[str, Any] | None = None,
        *,
        state_names: Sequence[str] = STATE_NAMES,
        lane_width: float = LANE_WIDTH,
    ) -> None:
        names = tuple(str(c) for c in state_names)
        missing = [c for c in self.READS if c not in names]
        if missing:
            raise ConfigError(
                f"GridInvariantSet reads the columns {list(self.READS)}; the layout {list(names)} "
                f"lacks {missing}"
            )
        if not (math.isfinite(lane_width) and lane_width > 0.0):
            raise ConfigError(f"lane_width must be a positive number [m], got {lane_width!r}")
        self.state_names = names
        self.lane_width = float(lane_width)
        self.read_columns = tuple(names.index(c) for c in self.READS)  # positions of READS
        self._v_e, self._v_f, self._theta, self._d_l, self._d_f = self.read_columns
        self.d_axis = _uniform_axis(d_axis, "d")
        self.theta_axis = _uniform_axis(theta_axis, "theta")
        self.v_e_axis = _uniform_axis(v_e_axis, "v_e")
        self.v_f_axis = _uniform_axis(v_f_axis, "v_f")
        lat = np.asarray(lateral_value, dtype=np.float64)
        gap = np.asarray(required_gap, dtype=np.float64)
        if lat.shape != (self.d_axis.size, self.theta_axis.size):
            raise ConfigError(
                f"lateral_value has shape {lat.shape}, axes need "
                f"{(self.d_axis.size, self.theta_axis.size)}"
            )
        if gap.shape != (self.v_e_axis.size, self.v_f_axis.size):
            raise ConfigError(
                f"required_gap has shape {gap.shape}, axes need "
                f"{(self.v_e_axis.size, self.v_f_axis.size)}"
            )
        if not (np.all(np.isfinite(lat)) and np.all(np.isfinite(gap))):
            raise ConfigError("invariant set tables must be finite")
        if self.v_e_axis[0] != 0.0 or self.v_f_axis[0] != 0.0:
            raise ConfigError("speed axes must start at 0 m/s")
        for name, value in (
            ("lateral_level", lateral_level),
            ("gap_margin", gap_margin),
            ("vehicle_length", vehicle_length),
        ):
            if not (math.isfinite(value) and value >= 0.0):
                raise ConfigError(f"{name} must be a finite non-negative number, got {value!r}")
        if lateral_level >= 0.5 * self.lane_width:
            raise ConfigError(
                f"lateral_level {lateral_level} m would allow lane departure on a "
                f"{self.lane_width} m lane"
            )
        if np.any(gap < 0.0):
            raise ConfigError("required gaps must be >= 0 m (R must exclude collisions)")
        self.lateral_value = lat
        self.lateral_level = float(lateral_level)
        self.required_gap_table = gap
        self.gap_margin = float(gap_margin)
        self.vehicle_length = float(vehicle_length)
        self.metadata: dict[str, Any] = dict(metadata or {})

    # -------------------------------------------------------------- membership
    def lateral(self, d_l: FloatArray, theta: FloatArray) -> FloatArray:
        """``(N,)`` interpolated lateral value [m]; ``+inf`` off the grid or for NaN."""
        pts = np.stack([np.asarray(d_l, dtype=np.float64), np.asarray(theta, dtype=np.float64)], 1)
        val, inside = interpolate_grid(self.lateral_value, (self.d_axis, self.theta_axis), pts)
        return np.where(inside, val, np.inf)

    def required_gap(self, v_e: FloatArray, v_f: FloatArray) -> FloatArray:
        """``(N,)`` required bumper gap [m] (margin included); ``+inf`` off the speed box."""
        pts = np.stack([np.asarray(v_e, dtype=np.float64), np.asarray(v_f, dtype=np.float64)], 1)
        val, inside = interpolate_grid(self.required_gap_table, (self.v_e_axis, self.v_f_axis), pts)
        return np.where(inside, val + self.gap_margin, np.inf)

    def margins(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``(lateral, gap)`` margins ``(N,)`` [m] of states ``(N, S)``: ``>= 0`` inside ``R``.

        ``lateral = d_lim - V_lat(d_L, theta)``, ``gap = d_F - W - g(v_E, v_F)``; ``-inf`` off
        the grids (and for NaN).
        """
        x = np.asarray(x, dtype=np.float64)
        s = len(self.state_names)
        if x.shape[-1] != s:
            raise ConfigError(
                f"this R reads states of {s} columns ({', '.join(self.state_names)}), got shape "
                f"{x.shape}"
            )
        x = x.reshape(-1, s)
        lat = self.lateral_level - self.lateral(x[:, self._d_l], x[:, self._theta])
        with np.errstate(invalid="ignore"):  # inf - inf gives NaN, read as -inf below
            gap = (
                x[:, self._d_f]
                - self.vehicle_length
                - self.required_gap(x[:, self._v_e], x[:, self._v_f])
            )
        lat = np.where(np.isnan(lat), -np.inf, lat)
        gap = np.where(np.isnan(gap), -np.inf, gap)
        return np.asarray(lat), np.asarray(gap)

    def contains(self, x: FloatArray, slack: float = 0.0) -> BoolArray:
        """``(N, S) -> (N,) bool`` (any leading shape): whether each state lies in ``R``.

        ``slack`` [m] grows ``R`` by that much lateral value and gap (used by the checks'
        tolerance); 0 is ``R`` itself.
        """
        x = np.asarray(x, dtype=np.float64)
        lead = x.shape[:-1]
        lat, gap = self.margins(x.reshape(-1, x.shape[-1]))
        return np.asarray((lat >= -slack) & (gap >= -slack)).reshape(lead)

    # -------------------------------------------------------------- geometry
    def bounding_box(self) -> tuple[FloatArray, FloatArray]:
        """``(lower, upper)`` ``(S,)`` box containing ``R`` (``+-inf`` for free columns)."""
        s = len(self.state_names)
        lo = np.full(s, -np.inf)
        hi = np.full(s, np.inf)
        inside = self.lateral_value <= self.lateral_level
        if inside.any():
            di, ti = np.nonzero(inside)
            step_d = self.d_axis[1] - self.d_axis[0]
            step_t = self.theta_axis[1] - self.theta_axis[0]
            lo[self._d_l] = max(self.d_axis[0], self.d_axis[di.min()] - step_d)
            hi[self._d_l] = min(self.d_axis[-1], self.d_axis[di.max()] + step_d)
            lo[self._theta] = max(self.theta_axis[0], self.theta_axis[ti.min()] - step_t)
            hi[self._theta] = min(self.theta_axis[-1], self.theta_axis[ti.max()] + step_t)
        lo[self._v_e], hi[self._v_e] = 0.0, self.v_e_axis[-1]
        lo[self._v_f], hi[self._v_f] = 0.0, self.v_f_axis[-1]
        lo[self._d_f] = self.vehicle_length + float(self.required_gap_table.min()) + self.gap_margin
        return lo, hi

    def __repr__(self) -> str:
        return (
            f"GridInvariantSet(lateral {self.lateral_value.shape} <= {self.lateral_level} m, "
            f"gap table {self.required_gap_table.shape} + {self.gap_margin:.3g} m, "
            f"v_E <= {self.v_e_axis[-1]}, v_F <= {self.v_f_axis[-1]} m/s)"
        )

    # -------------------------------------------------------------- files
    def to_arrays(self) -> dict[str, np.ndarray]:
        """Plain arrays (what :func:`save_invariant_set` writes; the layout and the lane width
        only when they are not the ACC's, so an ACC set's file is what it always was)."""
        extra: dict[str, np.ndarray] = {}
        if self.state_names != STATE_NAMES:
            extra["state_names"] = np.array(json.dumps(list(self.state_names)))
        if self.lane_width != LANE_WIDTH:
            extra["lane_width"] = np.array(self.lane_width)
        return {
            **extra,
            "format_version": np.array(FORMAT_VERSION, dtype=np.int64),
            "d_axis": self.d_axis,
            "theta_axis": self.theta_axis,
            "lateral_value": self.lateral_value,
            "lateral_level": np.array(self.lateral_level),
            "v_e_axis": self.v_e_axis,
            "v_f_axis": self.v_f_axis,
            "required_gap": self.required_gap_table,
            "gap_margin": np.array(self.gap_margin),
            "vehicle_length": np.array(self.vehicle_length),
            "metadata": np.array(json.dumps(self.metadata, sort_keys=True)),
        }


_KEYS: Final = (
    "format_version",
    "d_axis",
    "theta_axis",
    "lateral_value",
    "lateral_level",
    "v_e_axis",
    "v_f_axis",
    "required_gap",
    "gap_margin",
    "vehicle_length",
    "metadata",
)
_OPTIONAL_KEYS: Final = ("state_names", "lane_width")


def save_invariant_set(invariant_set: GridInvariantSet, path: str | Path) -> Path:
    """Write ``R`` to a compressed ``.npz`` of plain arrays (metadata as a JSON string)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with p.open("wb") as fh:
        np.savez_compressed(fh, **invariant_set.to_arrays())  # type: ignore[arg-type]
    return p


def load_invariant_set(path: str | Path | None = None) -> GridInvariantSet:
    """Read ``R`` from ``path`` (default: the set shipped with the package), validating it.

    Any problem (missing file, not an npz, missing or malformed array, wrong version, shapes
    that do not match) raises :class:`ConfigError` naming the file.
    """
    if path is None:
        ref = resources.files("percorr").joinpath(DEFAULT_INVARIANT_PATH)
        with resources.as_file(ref) as real:
            return _load(Path(real))
    return _load(Path(path))


def _load(p: Path) -> GridInvariantSet:
    if not p.is_file():
        raise ConfigError(f"invariant set file not found: {p}")
    try:
        with np.load(p, allow_pickle=False) as data:
            missing = [k for k in _KEYS if k not in data.files]
            if missing:
                raise ConfigError(f"{p}: not an invariant set file (missing {', '.join(missing)})")
            arrays = {k: np.asarray(data[k]) for k in _KEYS + _OPTIONAL_KEYS if k in data.files}
    except ConfigError:
        raise
    except Exception as exc:  # zipfile/pickle/format errors of a corrupt file
        raise ConfigError(f"{p}: cannot read invariant set ({type(exc).__name__}: {exc})") from None
    version = arrays["format_version"]
    if version.shape != () or int(version) != FORMAT_VERSION:
        raise ConfigError(
            f"{p}: invariant set format {version!r}, this version reads {FORMAT_VERSION}"
        )
    try:
        metadata = json.loads(str(arrays["metadata"]))
        scalars = {k: float(arrays[k]) for k in ("lateral_level", "gap_margin", "vehicle_length")}
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{p}: malformed invariant set metadata or scalars ({exc})") from None
    if not isinstance(metadata, dict):
        raise ConfigError(f"{p}: invariant set metadata must be a JSON object")
    try:
        names = (
            tuple(json.loads(str(arrays["state_names"])))
            if "state_names" in arrays
            else STATE_NAMES
        )
        lane = float(arrays["lane_width"]) if "lane_width" in arrays else LANE_WIDTH
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{p}: malformed invariant set layout ({exc})") from None
    try:
        return GridInvariantSet(
            arrays["d_axis"],
            arrays["theta_axis"],
            arrays["lateral_value"],
            scalars["lateral_level"],
            arrays["v_e_axis"],
            arrays["v_f_axis"],
            arrays["required_gap"],
            scalars["gap_margin"],
            scalars["vehicle_length"],
            metadata,
            state_names=names,
            lane_width=lane,
        )
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from None
