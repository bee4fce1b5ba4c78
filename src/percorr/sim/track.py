"""Lane-centre geometry built from straights, circular arcs and clothoids (numpy only).

A :class:`Track` is one lane described by its centreline, a chain of :class:`Segment` pieces
joined with continuous heading (G1; clothoids make the joints curvature-continuous as well), and
a start pose ``(x0, y0, yaw0)`` in the world frame (x east, y north, yaw counter-clockwise,
radians). The station ``s`` runs along the centreline from 0 to :attr:`Track.length`; the lateral
offset ``d`` is positive to the left of the direction of travel (see :mod:`percorr.types`).

Run-in and run-out. Outside ``[0, length]`` the centreline continues as straight lines along the
start and end headings, with zero curvature. The world can therefore place vehicles before the
start (run-in) and let them drive past the end (run-out) with a well-defined lane frame.

Evaluation. Straights and arcs use exact closed forms (the arc through the half-angle chord
``2 sin(kappa u / 2) / kappa``, stable for any curvature). A clothoid's heading is exact (a
quadratic in ``s``); its position comes from a table built once per track: positions at nodes
``h`` apart integrated with 8-point Gauss-Legendre quadrature per interval (error at round-off
level), and cubic Hermite interpolation between nodes using the exact unit tangent as the
derivative. The interpolation error is at most ``h**4 / 384 * max|p''''|`` with
``|p''''| <= |kappa|**3 + 3 |kappa| |dkappa/ds|``; ``h`` (at most 1 m and 0.05 rad of turn) is
chosen to keep that bound under 1 nm (the built-in clothoids use ``h`` = 0.60 m).

Projection (:meth:`Track.to_lane`) starts from the nearest point of a 0.5 m table of the
centreline (a k-d tree, so the right branch is found even when the lane comes back near itself)
and then iterates the osculating-circle step ``ds = atan2(a kappa, 1 - b kappa) / kappa`` with
``(a, b)`` the along/across components of the point relative to the current foot point. On a
straight or an arc this step lands on the exact foot point; on a clothoid the error shrinks
cubically, so three or four steps reach round-off.

All methods are vectorised over points (any input shape, float64 out, same shape as the input);
the only Python loops run over the handful of segments when a track is built.

Example::

    >>> import numpy as np
    >>> t = builtin_track("T1")
    >>> x, y = t.to_world(np.array([100.0]), np.array([1.0]))
    >>> s, d = t.to_lane(x, y)
    >>> bool(np.allclose([s[0], d[0]], [100.0, 1.0]))
    True
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, Literal

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial import cKDTree

from percorr.errors import ConfigError
from percorr.types import LANE_WIDTH, FloatArray, wrap_to_pi

__all__ = [
    "BUILTIN_TRACKS",
    "Segment",
    "SegmentKind",
    "Track",
    "builtin_track",
    "load_track_toml",
    "resolve_track",
]

SegmentKind = Literal["straight", "arc", "clothoid"]
_KINDS: Final = ("straight", "arc", "clothoid")

# Table and projection settings (see the module docstring).
_NODE_SPACING: Final = 1.0  # [m] largest clothoid node spacing
_NODE_TURN: Final = 0.05  # [rad] largest heading change between clothoid nodes
_NODE_TOL: Final = 1e-9  # [m] bound on the clothoid interpolation error
_PROJ_SPACING: Final = 0.5  # [m] spacing of the nearest-point table
_PROJ_MARGIN: Final = 50.0  # [m] run-in / run-out covered by the nearest-point table
_PROJ_MAX_ITER: Final = 8
_PROJ_TOL: Final = 1e-10  # [m] station change that ends the projection iterations
_GL_T, _GL_W = np.polynomial.legendre.leggauss(8)
_GL_T = 0.5 * (_GL_T + 1.0)  # nodes on [0, 1]
_GL_W = 0.5 * _GL_W


def _finite(value: float) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


@dataclass(frozen=True)
class Segment:
    """One piece of centreline with curvature linear in the local station ``u``.

    ``kappa(u) = curvature_start + (curvature_end - curvature_start) * u / length``; positive
    curvature turns left (counter-clockwise). Use the constructors :meth:`straight`,
    :meth:`arc` and :meth:`clothoid`.
    """

    kind: SegmentKind
    length: float  # [m] arc length, > 0
    curvature_start: float = 0.0  # [1/m] signed, positive = left
    curvature_end: float = 0.0  # [1/m] signed, positive = left

    def __post_init__(self) -> None:
        if self.kind not in _KINDS:
            raise ConfigError(f"segment kind must be one of {', '.join(_KINDS)}, got {self.kind!r}")
        if not _finite(self.length) or self.length <= 0.0:
            raise ConfigError(f"{self.kind} length must be a positive number, got {self.length!r}")
        for name in ("curvature_start", "curvature_end"):
            if not _finite(getattr(self, name)):
                raise ConfigError(f"{self.kind} {name} must be a finite number")
        k0, k1 = self.curvature_start, self.curvature_end
        if self.kind == "straight" and (k0 != 0.0 or k1 != 0.0):
            raise ConfigError("a straight has zero curvature; use an arc or a clothoid")
        if self.kind == "arc" and (k0 != k1 or k0 == 0.0):
            raise ConfigError(f"an arc needs one non-zero curvature, got {k0!r} and {k1!r}")
        if self.kind == "clothoid" and k0 == k1:
            raise ConfigError("a clothoid needs curvature_start != curvature_end")

    @classmethod
    def straight(cls, length: float) -> Segment:
        """A straight of ``length`` [m]."""
        return cls("straight", length)

    @classmethod
    def arc(cls, length: float, curvature: float) -> Segment:
        """A circular arc of ``length`` [m] and signed ``curvature`` [1/m] (left positive)."""
        return cls("arc", length, curvature, curvature)

    @classmethod
    def clothoid(cls, length: float, curvature_start: float, curvature_end: float) -> Segment:
        """A clothoid: curvature linear from ``curvature_start`` to ``curvature_end`` [1/m]."""
        return cls("clothoid", length, curvature_start, curvature_end)

    @property
    def turn(self) -> float:
        """Heading change over the segment [rad]."""
        return 0.5 * self.length * (self.curvature_start + self.curvature_end)

    @property
    def max_abs_curvature(self) -> float:
        """Largest ``|kappa|`` on the segment [1/m]."""
        return max(abs(self.curvature_start), abs(self.curvature_end))


def _as_float(a: ArrayLike) -> FloatArray:
    return np.asarray(a, dtype=np.float64)


@dataclass(frozen=True)
class Track:
    """A lane: centreline segments, lane width and start pose; lane-frame maps on arrays.

    Stations ``s`` are in [m] from the start, offsets ``d`` in [m] (left positive), headings in
    [rad]. Every query accepts arrays of any shape and returns float64 arrays of that shape.
    Beyond ``[0, length]`` the centreline continues straight (see the module docstring).
    The curvature must satisfy ``|kappa| <= 1 / (2 lane_width)`` so that the lane frame stays
    regular (``1 - kappa d > 0``) for offsets up to two lane widths on either side.
    """

    name: str
    segments: tuple[Segment, ...]
    lane_width: float = LANE_WIDTH  # [m]
    x0: float = 0.0  # [m] world x of the centreline at s = 0
    y0: float = 0.0  # [m] world y of the centreline at s = 0
    yaw0: float = 0.0  # [rad] lane heading at s = 0

    # Derived tables, filled in __post_init__.
    _ref_s: FloatArray = field(init=False, repr=False, compare=False)
    _bounds: FloatArray = field(init=False, repr=False, compare=False)
    _ref_x: FloatArray = field(init=False, repr=False, compare=False)
    _ref_y: FloatArray = field(init=False, repr=False, compare=False)
    _ref_psi: FloatArray = field(init=False, repr=False, compare=False)
    _k0: FloatArray = field(init=False, repr=False, compare=False)
    _dk: FloatArray = field(init=False, repr=False, compare=False)
    _is_clothoid: np.ndarray = field(init=False, repr=False, compare=False)
    _tab_h: FloatArray = field(init=False, repr=False, compare=False)
    _tab_off: np.ndarray = field(init=False, repr=False, compare=False)
    _tab_nint: np.ndarray = field(init=False, repr=False, compare=False)
    _tab_x: FloatArray = field(init=False, repr=False, compare=False)
    _tab_y: FloatArray = field(init=False, repr=False, compare=False)
    _tab_c: FloatArray = field(init=False, repr=False, compare=False)
    _tab_s: FloatArray = field(init=False, repr=False, compare=False)
    _proj_s: FloatArray = field(init=False, repr=False, compare=False)
    _proj_tree: Any = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError("track name must be a non-empty string")
        segs = tuple(self.segments)
        object.__setattr__(self, "segments", segs)
        if not segs or not all(isinstance(g, Segment) for g in segs):
            raise ConfigError(f"track {self.name!r}: segments must be a non-empty list of Segment")
        if not _finite(self.lane_width) or self.lane_width <= 0.0:
            raise ConfigError(f"track {self.name!r}: lane_width must be positive")
        for attr in ("x0", "y0", "yaw0"):
            if not _finite(getattr(self, attr)):
                raise ConfigError(f"track {self.name!r}: {attr} must be a finite number")
        k_max = 1.0 / (2.0 * self.lane_width)
        for i, g in enumerate(segs):
            if g.max_abs_curvature > k_max:
                raise ConfigError(
                    f"track {self.name!r}: segments[{i}] |curvature| {g.max_abs_curvature:.4g} 1/m "
                    f"exceeds 1/(2 lane_width) = {k_max:.4g} 1/m (radius below "
                    f"{1.0 / k_max:.3g} m)"
                )
        self._build()

    # ------------------------------------------------------------------ construction
    def _build(self) -> None:
        n = len(self.segments)
        ref_s = np.zeros(n + 2)
        ref_x = np.zeros(n + 2)
        ref_y = np.zeros(n + 2)
        ref_psi = np.zeros(n + 2)
        k0 = np.zeros(n + 2)
        dk = np.zeros(n + 2)
        is_cl = np.zeros(n + 2, dtype=bool)
        tab_h = np.ones(n + 2)
        tab_off = np.zeros(n + 2, dtype=np.int64)
        tab_nint = np.ones(n + 2, dtype=np.int64)
        # The table starts with one dummy interval so that non-clothoid lookups stay in range.
        tx: list[FloatArray] = [np.zeros(2)]
        ty: list[FloatArray] = [np.zeros(2)]
        tpsi: list[FloatArray] = [np.zeros(2)]
        offset = 2

        s, x, y, psi = 0.0, float(self.x0), float(self.y0), float(self.yaw0)
        ref_x[0], ref_y[0], ref_psi[0] = x, y, psi  # run-in: straight back from the start
        for i, g in enumerate(self.segments, start=1):
            ref_s[i], ref_x[i], ref_y[i], ref_psi[i] = s, x, y, psi
            k0[i] = g.curvature_start
            dk[i] = (g.curvature_end - g.curvature_start) / g.length
            L = g.length
            if g.kind == "clothoid":
                k_max = g.max_abs_curvature
                p4 = k_max**3 + 3.0 * k_max * abs(dk[i])  # bound on |p''''|
                h_err = (384.0 * _NODE_TOL / p4) ** 0.25
                h_target = min(_NODE_SPACING, _NODE_TURN / k_max, h_err)
                nint = max(1, math.ceil(L / h_target))
                h = L / nint
                u_nodes = h * np.arange(nint + 1)
                u_gl = u_nodes[:-1, None] + h * _GL_T[None, :]
                psi_gl = psi + k0[i] * u_gl + 0.5 * dk[i] * u_gl**2
                dx = h * (np.cos(psi_gl) @ _GL_W)
                dy = h * (np.sin(psi_gl) @ _GL_W)
                xs = x + np.concatenate([[0.0], np.cumsum(dx)])
                ys = y + np.concatenate([[0.0], np.cumsum(dy)])
                is_cl[i] = True
                tab_h[i], tab_off[i], tab_nint[i] = h, offset, nint
                tx.append(xs)
                ty.append(ys)
                tpsi.append(psi + k0[i] * u_nodes + 0.5 * dk[i] * u_nodes**2)
                offset += nint + 1
                x, y = float(xs[-1]), float(ys[-1])
            else:
                half = 0.5 * g.curvature_start * L
                chord = L * float(np.sinc(half / np.pi))
                x += chord * math.cos(psi + half)
                y += chord * math.sin(psi + half)
            psi += g.turn
            s += L
        ref_s[n + 1], ref_x[n + 1], ref_y[n + 1], ref_psi[n + 1] = s, x, y, psi

        sets = object.__setattr__
        sets(self, "_ref_s", ref_s)
        sets(self, "_bounds", np.append(ref_s[1 : n + 1], s))
        sets(self, "_ref_x", ref_x)
        sets(self, "_ref_y", ref_y)
        sets(self, "_ref_psi", ref_psi)
        sets(self, "_k0", k0)
        sets(self, "_dk", dk)
        sets(self, "_is_clothoid", is_cl)
        sets(self, "_tab_h", tab_h)
        sets(self, "_tab_off", tab_off)
        sets(self, "_tab_nint", tab_nint)
        sets(self, "_tab_x", np.concatenate(tx))
        sets(self, "_tab_y", np.concatenate(ty))
        all_psi = np.concatenate(tpsi)
        sets(self, "_tab_c", np.cos(all_psi))
        sets(self, "_tab_s", np.sin(all_psi))

        n_proj = math.ceil((s + 2.0 * _PROJ_MARGIN) / _PROJ_SPACING) + 1
        proj_s = np.linspace(-_PROJ_MARGIN, s + _PROJ_MARGIN, n_proj)
        px, py, _, _ = self._eval(proj_s)
        sets(self, "_proj_s", proj_s)
        sets(self, "_proj_tree", cKDTree(np.stack([px, py], axis=1)))

    # ------------------------------------------------------------------ evaluation core
    def _eval(self, s: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """``(x, y, psi, kappa)`` of the centreline at flat stations ``s`` (N,)."""
        idx = np.searchsorted(self._bounds, s, side="right")
        u = s - self._ref_s[idx]
        k0 = self._k0[idx]
        dk = self._dk[idx]
        psi0 = self._ref_psi[idx]
        psi = psi0 + u * (k0 + 0.5 * dk * u)
        kappa = k0 + dk * u
        half = 0.5 * k0 * u
        chord = u * np.sinc(half / np.pi)
        x = self._ref_x[idx] + chord * np.cos(psi0 + half)
        y = self._ref_y[idx] + chord * np.sin(psi0 + half)
        cl = self._is_clothoid[idx]
        if np.any(cl):
            h = self._tab_h[idx]
            r = u / h
            j = np.clip(np.floor(r).astype(np.int64), 0, self._tab_nint[idx] - 1)
            t = r - j
            g = self._tab_off[idx] + j
            t2 = t * t
            t3 = t2 * t
            h00 = 2.0 * t3 - 3.0 * t2 + 1.0
            h10 = (t3 - 2.0 * t2 + t) * h
            h01 = 3.0 * t2 - 2.0 * t3
            h11 = (t3 - t2) * h
            tx, ty, tc, ts = self._tab_x, self._tab_y, self._tab_c, self._tab_s
            xc = h00 * tx[g] + h10 * tc[g] + h01 * tx[g + 1] + h11 * tc[g + 1]
            yc = h00 * ty[g] + h10 * ts[g] + h01 * ty[g + 1] + h11 * ts[g + 1]
            x = np.where(cl, xc, x)
            y = np.where(cl, yc, y)
        return x, y, psi, kappa

    # ------------------------------------------------------------------ public API
    @property
    def length(self) -> float:
        """Centreline length between the start and the end of the last segment [m]."""
        return float(self._ref_s[-1])

    @property
    def segment_starts(self) -> FloatArray:
        """``(n_segments,) float64 [m]``: station where each segment begins."""
        return self._ref_s[1:-1].copy()

    @property
    def max_abs_curvature(self) -> float:
        """Largest ``|kappa|`` along the track [1/m]."""
        return max(g.max_abs_curvature for g in self.segments)

    def pose_at(self, s: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Centreline pose at stations ``s`` [m]: ``(x [m], y [m], yaw [rad])``.

        The yaw is continuous along ``s`` (``yaw0`` plus the accumulated turn), not wrapped.
        """
        sa = _as_float(s)
        x, y, psi, _ = self._eval(sa.ravel())
        return x.reshape(sa.shape), y.reshape(sa.shape), psi.reshape(sa.shape)

    def heading_at(self, s: ArrayLike) -> FloatArray:
        """Lane heading at ``s`` [rad], continuous along ``s`` (not wrapped)."""
        return self.pose_at(s)[2]

    def curvature_at(self, s: ArrayLike) -> FloatArray:
        """Signed curvature at ``s`` [1/m], left positive; zero on run-in and run-out."""
        sa = _as_float(s)
        return self._eval(sa.ravel())[3].reshape(sa.shape)

    def to_world(self, s: ArrayLike, d: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """World position ``(x, y)`` [m] of lane coordinates ``(s, d)`` [m], d left positive."""
        sa, da = np.broadcast_arrays(_as_float(s), _as_float(d))
        x, y, psi, _ = self._eval(sa.ravel())
        df = da.ravel()
        x = x - df * np.sin(psi)
        y = y + df * np.cos(psi)
        return x.reshape(sa.shape), y.reshape(sa.shape)

    def to_lane(self, x: ArrayLike, y: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Nearest-point projection of world points onto the centreline: ``(s, d)`` [m].

        Exact (to round-off) on straights and arcs, and on clothoids after a few iterations.
        """
        xa, ya = np.broadcast_arrays(_as_float(x), _as_float(y))
        qx, qy = xa.ravel(), ya.ravel()
        _, nearest = self._proj_tree.query(np.stack([qx, qy], axis=1))
        s = self._proj_s[nearest]
        d = np.zeros_like(s)
        todo = np.arange(s.size)  # points still iterating: each stops on its own step size
        for _ in range(_PROJ_MAX_ITER):
            if todo.size == 0:
                break
            px, py, psi, kappa = self._eval(s[todo])
            c, sn = np.cos(psi), np.sin(psi)
            wx, wy = qx[todo] - px, qy[todo] - py
            a = wx * c + wy * sn
            dt = wy * c - wx * sn
            flat = kappa == 0.0
            k = np.where(flat, 1.0, kappa)
            ds = np.where(flat, a, np.arctan2(a * k, 1.0 - dt * k) / k)
            s[todo] = s[todo] + ds
            d[todo] = dt
            # Once the step is at round-off, the offset measured from the previous foot point
            # differs from the final one by O(kappa ds^2): no further evaluation is needed.
            # A point stops when its own step does, so its result does not depend on the
            # other points of the call.
            todo = todo[np.abs(ds) >= _PROJ_TOL]
        return s.reshape(xa.shape), d.reshape(xa.shape)

    def heading_error(self, s: ArrayLike, yaw: ArrayLike) -> FloatArray:
        """``wrap_to_pi(yaw - lane heading at s)`` [rad], positive = pointing left of the lane."""
        sa, ya = np.broadcast_arrays(_as_float(s), _as_float(yaw))
        return wrap_to_pi(ya - self.heading_at(sa))


# ---------------------------------------------------------------------- built-in tracks
_CURVE_RADIUS: Final = 150.0  # [m]
_RUN_IN: Final = 80.0  # [m]
_TRANSITION: Final = 50.0  # [m]
_TOTAL_TURN: Final = 0.5 * math.pi  # [rad]
_TRACK_LENGTH: Final = 450.0  # [m]


def _curve_track(name: str, sign: float) -> Track:
    k = sign / _CURVE_RADIUS
    arc_len = (_TOTAL_TURN - _TRANSITION / _CURVE_RADIUS) * _CURVE_RADIUS
    run_out = _TRACK_LENGTH - _RUN_IN - 2.0 * _TRANSITION - arc_len
    return Track(
        name=name,
        segments=(
            Segment.straight(_RUN_IN),
            Segment.clothoid(_TRANSITION, 0.0, k),
            Segment.arc(arc_len, k),
            Segment.clothoid(_TRANSITION, k, 0.0),
            Segment.straight(run_out),
        ),
    )


def _t1() -> Track:
    """T1, a 90 degree left curve, 450 m.

    80 m straight, 50 m clothoid (curvature 0 to 1/150 1/m), 185.6 m arc of radius 150 m,
    50 m clothoid back to zero, 84.4 m straight. Each clothoid turns 1/6 rad (9.5 degrees) and
    the arc 1.237 rad (70.9 degrees). Steady lateral acceleration ``v**2 / R`` on the arc:
    1.5 m/s^2 at 15 m/s, 2.7 m/s^2 at 20 m/s, 4.2 m/s^2 at 25 m/s. A lane keeper without
    curvature preview must hold a yaw rate of ``v / R`` = 0.13 rad/s at 20 m/s from feedback
    alone, which shows up as a steady lateral offset; the peak lateral jerk through the
    transitions is ``v**3 / (R * 50 m)`` = 1.1 m/s^3 at 20 m/s.
    """
    return _curve_track("T1", 1.0)


def _t2() -> Track:
    """T2, the mirror image of T1: a 90 degree right curve with the same numbers."""
    return _curve_track("T2", -1.0)


def _t3() -> Track:
    """T3, a 450 m straight."""
    return Track(name="T3", segments=(Segment.straight(_TRACK_LENGTH),))


_BUILDERS: Final = {"T1": _t1, "T2": _t2, "T3": _t3}
BUILTIN_TRACKS: Final[tuple[str, ...]] = tuple(_BUILDERS)


def builtin_track(name: str) -> Track:
    """The built-in track ``name`` (``"T1"``, ``"T2"`` or ``"T3"``; case-insensitive).

    T1 is a 90 degree left curve (radius 150 m with 50 m clothoid transitions), T2 its mirror
    image, T3 a straight; all three are 450 m long. Raises :class:`ConfigError` for other names.
    """
    key = name.strip().upper() if isinstance(name, str) else ""
    if key not in _BUILDERS:
        raise ConfigError(f"unknown track {name!r}; known tracks: {', '.join(BUILTIN_TRACKS)}")
    return _BUILDERS[key]()


# ---------------------------------------------------------------------- TOML files
_TOP_KEYS: Final = ("name", "lane_width", "start", "segments")
_SEG_KEYS: Final = {
    "straight": ("kind", "length"),
    "arc": ("kind", "length", "curvature"),
    "clothoid": ("kind", "length", "curvature_start", "curvature_end"),
}


def _number(value: object, where: str) -> float:
    if not _finite(value):  # type: ignore[arg-type]
        raise ConfigError(f"{where}: expected a finite number, got {value!r}")
    return float(value)  # type: ignore[arg-type]


def _segment_from_table(table: object, where: str) -> Segment:
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: expected a table ([[segments]])")
    kind = table.get("kind")
    if kind not in _SEG_KEYS:
        raise ConfigError(f"{where}.kind: expected one of {', '.join(_KINDS)}, got {kind!r}")
    allowed = _SEG_KEYS[kind]
    for key in table:
        if key not in allowed:
            raise ConfigError(
                f"{where}.{key}: unknown key for kind {kind!r} (allowed: {', '.join(allowed)})"
            )
    for key in allowed:
        if key not in table:
            raise ConfigError(
                f"{where}.{key}: missing (kind {kind!r} needs {', '.join(allowed[1:])})"
            )
    length = _number(table["length"], f"{where}.length")
    if length <= 0.0:
        raise ConfigError(f"{where}.length: must be positive, got {length:g}")
    if kind == "straight":
        return Segment.straight(length)
    if kind == "arc":
        k = _number(table["curvature"], f"{where}.curvature")
        if k == 0.0:
            raise ConfigError(f"{where}.curvature: an arc needs non-zero curvature")
        return Segment.arc(length, k)
    k0 = _number(table["curvature_start"], f"{where}.curvature_start")
    k1 = _number(table["curvature_end"], f"{where}.curvature_end")
    if k0 == k1:
        raise ConfigError(f"{where}.curvature_end: must differ from curvature_start")
    return Segment.clothoid(length, k0, k1)


def _track_from_mapping(data: dict[str, Any], source: str) -> Track:
    for key in data:
        if key not in _TOP_KEYS:
            raise ConfigError(f"{source}: {key}: unknown key (allowed: {', '.join(_TOP_KEYS)})")
    name = data.get("name")
    if not isinstance(name, str) or not name.strip():
        raise ConfigError(f"{source}: name: missing or not a non-empty string")
    lane_width = LANE_WIDTH
    if "lane_width" in data:
        lane_width = _number(data["lane_width"], f"{source}: lane_width")
        if lane_width <= 0.0:
            raise ConfigError(f"{source}: lane_width: must be positive, got {lane_width:g}")
    start = data.get("start", [0.0, 0.0, 0.0])
    if not isinstance(start, list) or len(start) != 3:
        raise ConfigError(f"{source}: start: expected [x, y, yaw], got {start!r}")
    x0, y0, yaw0 = (_number(v, f"{source}: start[{i}]") for i, v in enumerate(start))
    raw = data.get("segments")
    if not isinstance(raw, list) or not raw:
        raise ConfigError(f"{source}: segments: missing; add at least one [[segments]] table")
    segments = tuple(_segment_from_table(t, f"{source}: segments[{i}]") for i, t in enumerate(raw))
    try:
        return Track(name.strip(), segments, lane_width=lane_width, x0=x0, y0=y0, yaw0=yaw0)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def load_track_toml(path: str | Path) -> Track:
    """Read a custom track from a TOML file.

    Schema::

        name = "my_track"
        lane_width = 3.5          # [m], optional (default 3.5)
        start = [0.0, 0.0, 0.0]   # [m, m, rad], optional (default the origin heading east)

        [[segments]]
        kind = "straight"         # keys: length
        length = 50.0
        [[segments]]
        kind = "arc"              # keys: length, curvature (1/m, left positive)
        length = 80.0
        curvature = 0.008
        [[segments]]
        kind = "clothoid"         # keys: length, curvature_start, curvature_end
        length = 40.0
        curvature_start = 0.008
        curvature_end = 0.0

    Any problem (unreadable or malformed file, unknown or missing key, wrong type, non-positive
    length, curvature too large for the lane width) raises :class:`ConfigError` with one line
    naming the file and the field.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read track file ({exc.strerror or exc})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: malformed TOML: {exc}") from None
    return _track_from_mapping(data, str(p))


def resolve_track(name_or_path: str) -> Track:
    """A built-in track by name (``"T1"``), or a custom one from a path ending in ``.toml``."""
    if name_or_path.strip().lower().endswith(".toml"):
        return load_track_toml(name_or_path.strip())
    return builtin_track(name_or_path)
