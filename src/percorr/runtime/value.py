"""Risk read off the invariant set ``R``, and two correctors built on it: ``value`` and
``channelwise``.

The paper's ``J`` measures distance to the *unsafe* set column by column; Theorem 1 needs more:
Definition 2 asks that a control keeping the riskier state in ``R`` keeps the less risky one in
``R`` too. On lane keeping the paper's weights make the ``d_L`` term dominate everywhere in ``R``,
so ``J`` orders states by ``|d_L|`` and ignores ``theta`` (and, in the ACC loop, never makes
``d_F`` pessimistic). This module offers a risk whose order is that of ``R`` itself.

``R`` is a product ``R_lat x R_long`` (:class:`~percorr.contracts.GridInvariantSet`), and each
factor has its own measure of how close a state is to leaving it, as a share of the way to the
boundary (0 deep inside, 1 on the boundary, above 1 outside):

* lateral: ``V_lat(d_L, theta) / d_lim``, with ``V_lat`` the viability table's worst future
  value (``R_lat = {V_lat <= d_lim}``);
* longitudinal: ``(W + g(v_E, v_F)) / d_F``, the required centre-to-centre distance over the
  actual one (``R_long = {d_F >= W + g}``).

:class:`ValueRisk` is their maximum: one scalar ``J``. The two correctors pick ``x_hat`` from the
set's candidates inside ``R``:

* ``value``: the candidate of largest scalar ``J`` (like ``C_J``, with ``J`` from ``R``). The
  candidates are the samples plus a ``grid x grid`` lattice over the set's ``(theta, d_L)`` box
  (the other columns at the box centre) and the box's riskiest gap (lateral columns at the box
  centre), so the argmax does not depend on samples reaching the risky corner.
* ``channelwise``: the lateral columns from the lateral-riskiest candidate inside ``R_lat``, the
  gap from the longitudinal-riskiest candidate inside ``R_long`` (the smallest ``d_F`` of the set
  inside ``R_long``), each chosen separately. The steering then acts on the riskiest lateral
  state and the pedals on the riskiest gap.

Why ``channelwise`` is valid only for products: combining coordinates of two different
candidates gives a state that need not belong to the set, nor to ``R``. Both hold when the set is
a box (any mix of its coordinates is in the box) and ``R`` is a product whose factors read
disjoint columns (a mix of a point of ``R_lat`` and one of ``R_long`` is in ``R``). The
argument also needs each channel to be kept in its own factor by its own control: ``R_lat`` was
computed for any speed and any pedal (so whatever the pedals do, the steering alone decides
``R_lat``), and ``R_long`` for any lateral offset within the lane. For a set that is not a box
(a union of balls, the raw samples) or an ``R`` whose factors share columns, the mix can leave
the set or ``R``, and the method does not apply.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from percorr.contracts.sets import SampleSet
from percorr.errors import ConfigError
from percorr.runtime.corrector import Contract, Correction, check_context, check_observe
from percorr.runtime.invariant import GridInvariantSet
from percorr.types import (
    D_F,
    D_L,
    STATE_DIM,
    STATE_NAMES,
    THETA,
    V_E,
    V_F,
    BoolArray,
    FloatArray,
    observation_from_state,
)

__all__ = ["CHOICES", "ValueCorrector", "ValueRisk"]

CHOICES = ("value", "channelwise")
Choice = Literal["value", "channelwise"]


@dataclass(frozen=True, eq=False)
class ValueRisk:
    """``J`` over the 7-column state read off a grid invariant set (see the module docstring).

    All methods take ``(..., 7)`` states and return ``(...)`` shares (``inf`` off ``R``'s grids).
    """

    invariant_set: GridInvariantSet

    @property
    def dim(self) -> int:
        return STATE_DIM

    def lateral(self, x: FloatArray) -> FloatArray:
        """``V_lat(d_L, theta) / d_lim``: ``<= 1`` exactly on ``R_lat``."""
        x = np.asarray(x, dtype=np.float64)
        lead = x.shape[:-1]
        flat = x.reshape(-1, x.shape[-1])
        v = self.invariant_set.lateral(flat[:, D_L], flat[:, THETA])
        return np.asarray(v / self.invariant_set.lateral_level).reshape(lead)

    def longitudinal(self, x: FloatArray) -> FloatArray:
        """``(W + g(v_E, v_F)) / d_F``: ``<= 1`` exactly on ``R_long`` (``inf`` if ``d_F <= 0``)."""
        x = np.asarray(x, dtype=np.float64)
        lead = x.shape[:-1]
        flat = x.reshape(-1, x.shape[-1])
        need = self.invariant_set.vehicle_length + self.invariant_set.required_gap(
            flat[:, V_E], flat[:, V_F]
        )
        d_f = flat[:, D_F]
        out = np.full(d_f.shape, np.inf)
        with np.errstate(invalid="ignore"):  # inf / inf -> NaN, read as inf below
            np.divide(need, d_f, out=out, where=d_f > 0.0)
        return np.asarray(np.where(np.isnan(out), np.inf, out)).reshape(lead)

    def __call__(self, x: FloatArray) -> FloatArray:
        """The scalar ``J = max(lateral, longitudinal)``."""
        return np.asarray(np.maximum(self.lateral(x), self.longitudinal(x)))

    def inside(self, x: FloatArray) -> tuple[BoolArray, BoolArray]:
        """``(in R_lat, in R_long)`` of ``(..., 7)`` states, by ``R``'s own margins (the same
        test as ``R.contains``, free of the rounding of the shares)."""
        x = np.asarray(x, dtype=np.float64)
        lead = x.shape[:-1]
        lat, gap = self.invariant_set.margins(x.reshape(-1, x.shape[-1]))
        return np.asarray(lat >= 0.0).reshape(lead), np.asarray(gap >= 0.0).reshape(lead)


class ValueCorrector:
    """``y -> h*(x_hat)`` with ``x_hat`` chosen by :class:`ValueRisk` (``value`` or
    ``channelwise``); the same interface as :class:`~percorr.contracts.RuntimeCorrector`.

    Args:
        contract: any contract covering (a subset of) ``theta, d_L, d_F``.
        invariant_set: the grid ``R`` (a product of a lateral and a longitudinal factor).
        choice: ``"value"`` or ``"channelwise"`` (module docstring).
        grid: lattice points per lateral column over the set's box (``grid**2`` candidates);
            ``grid = 9`` cuts a typical set box (1.5 m by 0.2 rad in fog) into cells smaller than
            the typical one-step motion at speed (0.2 m, 0.025 rad).
        observe: ``h*`` for the corrected observation.
        calibrated: use the conformally calibrated set.

    Columns the contract does not cover come from ``context`` (as for ``RuntimeCorrector``).
    """

    def __init__(
        self,
        contract: Contract,
        invariant_set: GridInvariantSet,
        choice: Choice = "channelwise",
        *,
        grid: int = 9,
        state_names: Sequence[str] = STATE_NAMES,
        observe: Callable[[FloatArray], FloatArray] = observation_from_state,
        calibrated: bool = True,
    ) -> None:
        if choice not in CHOICES:
            raise ConfigError(f"choice must be one of {', '.join(CHOICES)}, got {choice!r}")
        if tuple(state_names) != STATE_NAMES:
            raise ConfigError("ValueCorrector works on the full 7-column state")
        if not isinstance(invariant_set, GridInvariantSet):
            raise ConfigError("ValueCorrector needs a GridInvariantSet (a product R)")
        if invariant_set.state_names != STATE_NAMES:
            raise ConfigError(
                f"ValueCorrector reads the ACC layout {list(STATE_NAMES)}; this R reads "
                f"{list(invariant_set.state_names)}: build the GridInvariantSet over that layout "
                "(its lane width and vehicle length are its own arguments)"
            )
        if grid < 2:
            raise ConfigError(f"grid must be >= 2, got {grid}")
        missing = [c for c in contract.x_names if c not in STATE_NAMES]
        if missing:
            raise ConfigError(f"contract columns {missing} are not state columns")
        self.contract = contract
        self.invariant_set = invariant_set
        self.risk = ValueRisk(invariant_set)
        self.choice: Choice = choice
        self.grid = int(grid)
        self.state_names = STATE_NAMES
        self.cols = np.asarray([STATE_NAMES.index(c) for c in contract.x_names], dtype=np.int64)
        self.observe = observe
        self.calibrated = calibrated
        check_observe(observe, STATE_NAMES)
        covered = set(self.cols.tolist())
        self._needed = [i for i in range(STATE_DIM) if i not in covered]

    # ------------------------------------------------------------------ candidates
    def _box(self, pset: SampleSet, base: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``(B, 7)`` corners of the set's box over the full state (context where uncovered)."""
        lo, hi = base.copy(), base.copy()
        lo[:, self.cols] = pset.lower
        hi[:, self.cols] = pset.upper
        return lo, hi

    def candidate_states(
        self, pset: SampleSet, context: FloatArray | None
    ) -> tuple[FloatArray, BoolArray]:
        """``(B, M, 7)`` candidates and ``(B, M)`` validity (inside the set's box).

        Order: the N samples, the ``grid**2`` lateral lattice (other columns at the box centre,
        ``d_F`` at the centre of the box's part inside ``R_long``, or the box's largest ``d_F``
        when none of it is), then the riskiest gap (the smallest ``d_F`` of the box inside
        ``R_long``, lateral columns at the box centre).
        """
        b, n, _ = pset.samples.shape
        if context is None and not self._needed:
            base = np.zeros((b, STATE_DIM))
        else:
            base = check_context(context, b, STATE_NAMES, self._needed, pset.names)
        lo, hi = self._box(pset, base)
        nonempty = np.all(lo <= hi, axis=1)
        g = self.grid
        m = n + g * g + 1
        cand = np.empty((b, m, STATE_DIM))
        cand[...] = base[:, None, :]
        cand[:, :n, self.cols] = pset.samples
        centre = 0.5 * (lo + hi)
        gap_lo = self._riskiest_gap(lo, hi)
        # lateral lattice
        t = np.linspace(0.0, 1.0, g)
        th = lo[:, THETA, None] + t[None, :] * (hi - lo)[:, THETA, None]
        dl = lo[:, D_L, None] + t[None, :] * (hi - lo)[:, D_L, None]
        lat = cand[:, n : n + g * g]
        lat[...] = centre[:, None, :]
        lat[:, :, THETA] = np.repeat(th, g, axis=1)
        lat[:, :, D_L] = np.tile(dl, (1, g))
        # a box entirely below R_long has gap_lo above it: its lattice keeps the box's own
        # largest gap, so that even a flagged row's choice lies in the set
        lat_gap = np.minimum(0.5 * (np.maximum(gap_lo, lo[:, D_F]) + hi[:, D_F]), hi[:, D_F])
        lat[:, :, D_F] = lat_gap[:, None]
        # riskiest gap
        cand[:, -1] = centre
        cand[:, -1, D_F] = gap_lo
        valid = np.ones((b, m), dtype=bool)
        valid[:, :n] = pset.sample_inside()
        valid[:, n:] = nonempty[:, None]
        valid[:, -1] &= gap_lo <= hi[:, D_F]
        return cand, valid

    def _riskiest_gap(self, lo: FloatArray, hi: FloatArray) -> FloatArray:
        """``(B,)`` the smallest ``d_F`` of the box inside ``R_long`` (speeds at the box centre)."""
        c = 0.5 * (lo + hi)
        need = self.invariant_set.vehicle_length + self.invariant_set.required_gap(
            c[:, V_E], c[:, V_F]
        )
        gap = np.maximum(lo[:, D_F], need)
        # step inwards by rounding units where ``d_F - W - g`` rounds below 0 at ``need``
        base = np.zeros((gap.shape[0], STATE_DIM))
        base[:, V_E], base[:, V_F] = c[:, V_E], c[:, V_F]
        for _ in range(8):
            base[:, D_F] = gap
            _, margin = self.invariant_set.margins(base)
            short = margin < 0.0
            if not short.any():
                break
            gap = np.where(short, np.nextafter(gap - margin, np.inf), gap)
        return np.asarray(gap)

    # ------------------------------------------------------------------ choice
    def correct(self, y: FloatArray, context: FloatArray | None = None) -> Correction:
        """Correct a batch of observations ``y (B, dy)``; see :class:`Correction`."""
        y = np.asarray(y, dtype=np.float64)
        pset = self.contract.predict_set(y, calibrated=self.calibrated)
        return self.correct_set(pset, y, context)

    def correct_set(
        self, pset: SampleSet, y: FloatArray, context: FloatArray | None = None
    ) -> Correction:
        """The correction for sets already predicted from ``y (B, dy)`` (a monitor may have
        changed them): as :meth:`correct` without the prediction."""
        del y  # the choice reads only the set and the context
        cand, valid = self.candidate_states(pset, context)
        b = cand.shape[0]
        rows = np.arange(b)
        j_lat = self.risk.lateral(cand)
        j_long = self.risk.longitudinal(cand)
        ok_lat, ok_long = self.risk.inside(cand)
        in_lat = valid & ok_lat
        in_long = valid & ok_long
        if self.choice == "value":
            inside = in_lat & in_long
            j = np.maximum(j_lat, j_long)
            idx, fallback = _argmax_inside(j, inside, valid)
            x_hat = cand[rows, idx]
            n_inside = inside.sum(axis=1)
        else:
            i_lat, fb_lat = _argmax_inside(j_lat, in_lat, valid)
            i_long, fb_long = _argmax_inside(j_long, in_long, valid)
            x_hat = cand[rows, i_lat].copy()
            x_hat[:, D_F] = cand[rows, i_long, D_F]
            idx, fallback = i_lat, fb_lat | fb_long
            n_inside = np.minimum(in_lat.sum(axis=1), in_long.sum(axis=1))
        y_hat = np.asarray(self.observe(x_hat), dtype=np.float64)
        return Correction(
            x_hat=x_hat,
            risk=self.risk(x_hat),
            index=idx.astype(np.int64),
            n_inside=n_inside.astype(np.int64),
            fallback=np.asarray(fallback),
            y_hat=y_hat,
            set=pset,
        )

    def __call__(self, y: FloatArray, context: FloatArray | None = None) -> FloatArray:
        """``(B, dy) -> (B, dy)`` corrected observations."""
        res = self.correct(y, context)
        assert res.y_hat is not None
        return res.y_hat


def _argmax_inside(
    j: FloatArray, inside: BoolArray, valid: BoolArray
) -> tuple[np.ndarray, BoolArray]:
    """Row-wise argmax of ``j`` over ``inside``; rows with none take the riskiest valid one
    (any candidate if none is valid) and are flagged. Ties go to the lowest index."""
    any_inside = inside.any(axis=1)
    idx = np.where(inside, j, -np.inf).argmax(axis=1)
    if not any_inside.all():
        pool = np.where(valid.any(axis=1, keepdims=True), valid, True)
        idx = np.where(any_inside, idx, np.where(pool, j, -np.inf).argmax(axis=1))
    return idx, np.asarray(~any_inside)
