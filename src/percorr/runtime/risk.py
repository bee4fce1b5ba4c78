"""The risk function ``J`` of the paper's risk heuristic.

``J(x) = max_i w_i / dist_i(x)`` (the L-infinity norm of weighted inverse distances), where
``dist_i(x)`` is the distance of ``x_i`` to the unsafe boundary of column ``i`` on the nearer side:
each column has a safe open interval ``(lower_i, upper_i)`` (either end may be infinite) and
``dist_i = min(x_i - lower_i, upper_i - x_i)``. Terms with ``w_i = 0`` are 0; a column on or past
its boundary with ``w_i > 0`` gives ``J = +inf``.

The paper's choice (``RiskFunction.paper()``), over ``(p_E, p_F, v_E, v_F, theta, d_L, d_F)``:
``w = (0, 0, 0, 0, 0.2, 0.4, 0.4)`` and boundary ``x^u = (0, 0, 0, 0, pi/2, L/2, W)``, with
``theta`` and ``d_L`` unsafe on both sides (``|theta| >= pi/2``, ``|d_L| >= L/2``) and ``d_F``
unsafe below ``W`` (collision). ``L`` and ``W`` and the layout come from a
:class:`~percorr.runtime.system.SystemSpec` (``system=``, default the ``"acc"`` preset: 3.5 m,
4.79 m, percorr's 7 columns).

What it does where Definition 2 fails: ``J`` is the largest weighted inverse distance, so inside
the set it is decided by one column alone, the one nearest its own boundary in weighted terms.
On lane keeping that is the lateral offset nearly everywhere, so the corrector hands the
controller the set's edge offset (the side nearer the lane edge) whatever the heading, and the
gap only when the lateral terms are small; with wide lateral sets the offset it reports flips
from one edge to the other between steps and the car swings. A risk read off the invariant set
(:class:`~percorr.runtime.value.ValueRisk`, or ``J(x) = x' P x`` for an ellipsoidal ``R``)
orders states by how hard they are to keep in ``R`` instead.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from percorr.errors import ConfigError
from percorr.runtime.system import SystemSpec, resolve_system
from percorr.types import FloatArray

__all__ = ["PAPER_RISK_WEIGHTS", "RiskFunction"]

PAPER_RISK_WEIGHTS = (0.0, 0.0, 0.0, 0.0, 0.2, 0.4, 0.4)


@dataclass(frozen=True)
class RiskFunction:
    """``J`` over states of ``D`` columns, evaluated batched on ``(..., D)`` arrays.

    Attributes:
        weights: ``w_i >= 0`` per column.
        safe_lower, safe_upper: the column's safe open interval; ``-inf``/``inf`` for none.
    """

    weights: tuple[float, ...]
    safe_lower: tuple[float, ...]
    safe_upper: tuple[float, ...]
    _act: np.ndarray | slice = field(init=False, repr=False, compare=False)
    _w: np.ndarray = field(init=False, repr=False, compare=False)
    _lo: np.ndarray = field(init=False, repr=False, compare=False)
    _hi: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        w = tuple(float(v) for v in self.weights)
        lo = tuple(float(v) for v in self.safe_lower)
        hi = tuple(float(v) for v in self.safe_upper)
        if not (len(w) == len(lo) == len(hi)) or not w:
            raise ConfigError("weights, safe_lower and safe_upper need the same non-zero length")
        if any(not math.isfinite(v) or v < 0 for v in w):
            raise ConfigError(f"risk weights must be finite and >= 0, got {w}")
        if any(not a < b for a, b in zip(lo, hi, strict=True)):
            raise ConfigError("every safe_lower must be below its safe_upper")
        object.__setattr__(self, "weights", w)
        object.__setattr__(self, "safe_lower", lo)
        object.__setattr__(self, "safe_upper", hi)
        act = np.flatnonzero(np.asarray(w) > 0)
        object.__setattr__(self, "_act", _as_index(act))
        object.__setattr__(self, "_w", np.asarray(w)[act])
        object.__setattr__(self, "_lo", np.asarray(lo)[act])
        object.__setattr__(self, "_hi", np.asarray(hi)[act])

    @classmethod
    def from_unsafe_boundary(
        cls,
        weights: Sequence[float],
        boundary: Sequence[float],
        two_sided: Sequence[bool],
    ) -> RiskFunction:
        """From the paper's ``x^u``: safe is ``|x_i| < x^u_i`` (two-sided) or ``x_i > x^u_i``.

        Columns with zero weight get no boundary at all.
        """
        lo, hi = [], []
        for w, b, two in zip(weights, boundary, two_sided, strict=True):
            if w == 0:
                lo.append(-math.inf)
                hi.append(math.inf)
            elif two:
                lo.append(-abs(b))
                hi.append(abs(b))
            else:
                lo.append(b)
                hi.append(math.inf)
        return cls(tuple(weights), tuple(lo), tuple(hi))

    @classmethod
    def paper(
        cls,
        weights: Sequence[float] | None = None,
        lane_width: float | None = None,
        vehicle_length: float | None = None,
        *,
        system: SystemSpec | str = "acc",
    ) -> RiskFunction:
        """The paper's J over a system's state (module docstring).

        Args:
            weights: one weight per state column (default: 0.2 on the heading, 0.4 on the
                lateral offset and 0.4 on the gap, 0 elsewhere: for ``"acc"`` that is
                :data:`PAPER_RISK_WEIGHTS`).
            lane_width: ``L`` [m] (default: the system's).
            vehicle_length: ``W`` [m] (default: the system's).
            system: the layout and constants, a :class:`~percorr.runtime.system.SystemSpec` or
                a preset name; ``"acc"`` (default) is percorr's own 7-column state with a 3.5 m
                lane and a 4.79 m car.

        Warning:
            This is the risk the paper specifies, not one shown to satisfy its Definition 2
            on your system; on lane keeping it does not (module docstring): check it, or use a
            risk read off your invariant set.
        """
        spec = resolve_system(system)
        cols = {spec.heading: 0.2, spec.lateral: 0.4, spec.gap: 0.4}
        if weights is None:
            weights = tuple(float(cols.get(c, 0.0)) for c in spec.state_names)
        if len(weights) != spec.dim:
            raise ConfigError(
                f"the paper's J over the {spec.name} state {list(spec.state_names)} needs "
                f"{spec.dim} weights, got {len(weights)}"
            )
        lane = spec.lane_width if lane_width is None else float(lane_width)
        length = spec.vehicle_length if vehicle_length is None else float(vehicle_length)
        # the paper's x^u: 0 (one-sided) for the columns it gives no boundary
        bound = {spec.heading: math.pi / 2, spec.lateral: lane / 2, spec.gap: length}
        boundary = tuple(float(bound.get(c, 0.0)) for c in spec.state_names)
        two_sided = tuple(c in (spec.heading, spec.lateral) for c in spec.state_names)
        return cls.from_unsafe_boundary(weights, boundary, two_sided)

    @property
    def dim(self) -> int:
        return len(self.weights)

    def __call__(self, x: FloatArray) -> FloatArray:
        """``(..., D) -> (...)`` risk, ``>= 0`` (``inf`` on or past an unsafe boundary)."""
        x = np.asarray(x, dtype=np.float64)
        if self._w.size == 0:
            return np.zeros(x.shape[:-1])
        xa = x[..., self._act]
        dist = np.minimum(xa - self._lo, self._hi - xa)
        term = np.full(dist.shape, np.inf)
        np.divide(self._w, dist, out=term, where=dist > 0)
        return _last_axis_max(term)

    def riskiest_point(
        self, lower: FloatArray, upper: FloatArray, centre: FloatArray | None = None
    ) -> FloatArray:
        """``(..., D)``: a maximiser of ``J`` over the box ``[lower, upper]`` (same shape).

        Each weighted term is largest at the box end nearer its unsafe boundary (the distance is
        concave in ``x_i``), and ``J`` is the largest term, so the maximum of ``J`` over the box
        is reached by moving just the column with the largest such term to that end; any value
        of the other columns inside the box keeps ``J`` at that maximum. The point returned
        moves that column (ties go to the lowest column index) and puts every other column at
        ``centre`` (clipped into the box), by default the box's midpoint. A typical value such
        as the samples' median is the better ``centre`` when a side of the box is very wide: the
        midpoint of a gap interval opened to "possibly out of view" reads as no lead at all.
        """
        lower = np.asarray(lower, dtype=np.float64)
        upper = np.asarray(upper, dtype=np.float64)
        if centre is None:
            out = 0.5 * (lower + upper)
        else:
            out = np.clip(np.asarray(centre, dtype=np.float64), lower, upper)
        if self._w.size == 0:
            return out
        act = self._act
        la, ua = lower[..., act], upper[..., act]
        d_lo = np.minimum(la - self._lo, self._hi - la)
        d_hi = np.minimum(ua - self._lo, self._hi - ua)
        end = np.where(d_lo <= d_hi, la, ua)
        dist = np.minimum(d_lo, d_hi)
        term = np.full(dist.shape, np.inf)
        np.divide(self._w, dist, out=term, where=dist > 0)
        pick = term.argmax(axis=-1)
        sub = out[..., act].copy()
        # move the picked column of each row to its end: rows flattened, plain indexing
        flat, ends = sub.reshape(-1, sub.shape[-1]), end.reshape(-1, end.shape[-1])
        rows = np.arange(flat.shape[0])
        picked = pick.reshape(-1)
        flat[rows, picked] = ends[rows, picked]  # flat is a view of sub (a fresh copy)
        out[..., act] = sub
        return out


def _last_axis_max(a: np.ndarray) -> FloatArray:
    """``a.max(axis=-1)`` to the bit (a maximum is exact in any order); for a few columns as
    column-wise maxima, which numpy runs faster than a reduction over a short last axis."""
    n = a.shape[-1]
    if a.ndim < 2 or not 2 <= n <= 8:
        return np.asarray(a.max(axis=-1))
    out = np.maximum(a[..., 0], a[..., 1])
    for k in range(2, n):
        np.maximum(out, a[..., k], out=out)
    return out


def _as_index(idx: np.ndarray) -> np.ndarray | slice:
    """A slice when ``idx`` is a run of consecutive columns (cheaper to index with)."""
    if idx.size and np.array_equal(idx, np.arange(idx[0], idx[0] + idx.size)):
        return slice(int(idx[0]), int(idx[0]) + int(idx.size))
    return idx
