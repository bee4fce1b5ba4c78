"""The corrector ``C_J`` and the runtime module ``y -> y_hat = h*(C_J(M^-1(y)))``.

``C_J`` picks, among candidate states of ``M^-1(y)`` that lie inside the invariant set ``R``, one
of largest risk ``J``. Candidates are the set's N samples and, with ``candidates="hull"``
(default), up to two points of its box from :meth:`RiskFunction.riskiest_point` (a maximiser of
``J`` over a box that moves only the riskiest column to its box end and leaves the others at the
samples' median): that of the box, and, when ``R`` is a :class:`BoxInvariantSet`, that of the
box intersected with ``R``. The second makes
``C_J`` the exact argmax of ``J`` over ``hull ∩ R`` for box-shaped ``R``; with
``candidates="samples"`` only the N samples are used, as in the paper.

Fallback (no candidate inside ``R``; can only happen if the contract failed to conform or the
state already left ``R``): ``"riskiest"`` (default) returns the riskiest candidate of the set
regardless of ``R`` (candidates the set excludes, such as samples outside a shrunk hull, are
never chosen unless the set has none), the cautious choice; ``"observation"`` passes ``y``
through unchanged. Either way the row is flagged in :attr:`Correction.fallback`. Ties in ``J``
go to the lowest candidate index.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from percorr.contracts.sets import Contract, SampleSet
from percorr.errors import ConfigError
from percorr.runtime.invariant import BoxInvariantSet, InvariantSet
from percorr.runtime.risk import RiskFunction
from percorr.types import STATE_NAMES, BoolArray, FloatArray, IntArray, observation_from_state

__all__ = ["Contract", "Correction", "RuntimeCorrector", "correct"]

Fallback = Literal["riskiest", "observation"]


@dataclass(frozen=True, eq=False)
class Correction:
    """Result of ``C_J`` for a batch of B observations.

    Attributes:
        x_hat: ``(B, S) float64`` chosen state per row.
        risk: ``(B,) float64`` ``J(x_hat)``.
        index: ``(B,) int64`` index of the chosen candidate (samples first, then box points).
        n_inside: ``(B,) int64`` candidates inside ``R``.
        fallback: ``(B,) bool`` rows where no candidate was inside ``R``.
        y_hat: ``(B, dy) float64`` ``h*(x_hat)`` (from :class:`RuntimeCorrector`), else ``None``.
        set: the predicted sets ``M^-1(y)`` the candidates came from (from
            :class:`RuntimeCorrector`), else ``None``.
    """

    x_hat: FloatArray
    risk: FloatArray
    index: IntArray
    n_inside: IntArray
    fallback: BoolArray
    y_hat: FloatArray | None = None
    set: SampleSet | None = None


def correct(
    candidates: FloatArray,
    invariant_set: InvariantSet,
    risk: RiskFunction,
    fallback: Fallback = "riskiest",
    valid: BoolArray | None = None,
) -> Correction:
    """Batched ``C_J``: the riskiest candidate inside ``R`` for each row.

    Args:
        candidates: ``(B, M, S)`` candidate states per row.
        invariant_set: ``R``; called once on ``(B * M, S)``.
        risk: ``J`` over the S columns.
        fallback: what a row with no candidate inside ``R`` gets (see the module docstring);
            with ``"observation"`` the state returned is the riskiest candidate too, the
            pass-through is done by :class:`RuntimeCorrector`.
        valid: optional ``(B, M) bool``; candidates marked ``False`` (not in the set) are
            treated like candidates outside ``R``.
    """
    b, m, s = candidates.shape
    inside = np.asarray(invariant_set.contains(candidates.reshape(b * m, s))).reshape(b, m)
    if valid is not None:
        inside &= valid
    j = risk(candidates)
    masked = np.where(inside, j, -np.inf)
    idx = masked.argmax(axis=1)
    any_inside = inside.any(axis=1)
    if not any_inside.all():
        # fallback: the riskiest candidate of the set (outside R), never one the set excludes
        pool = np.ones_like(inside) if valid is None else np.asarray(valid, dtype=bool)
        pool = np.where(pool.any(axis=1, keepdims=True), pool, True)
        idx = np.where(any_inside, idx, np.where(pool, j, -np.inf).argmax(axis=1))
    rows = np.arange(b)
    return Correction(
        x_hat=candidates[rows, idx],
        risk=j[rows, idx],
        index=idx,
        n_inside=inside.sum(axis=1),
        fallback=np.asarray(~any_inside),
    )


class RuntimeCorrector:
    """``y -> y_hat = h*(C_J(M^-1(y)))`` for a contract, an invariant set and a risk function.

    Args:
        contract: any :class:`Contract` (a fitted estimator or an exact contract).
        invariant_set: ``R`` over the full state (``S = len(state_names)`` columns).
        risk: ``J`` over the full state (default: the paper's).
        state_names: names of the full state columns (default: :data:`percorr.types.STATE_NAMES`);
            the contract's ``x_names`` must be among them.
        candidates: ``"hull"`` (samples + riskiest box points, default) or ``"samples"``.
        fallback: ``"riskiest"`` or ``"observation"``.
        observe: the perfect observer ``h*`` mapping ``(B, S)`` states to observations.
        calibrated: use the conformally calibrated set (estimators only).

    State columns the contract does not cover (e.g. ego speed from odometry) are taken from the
    ``context`` state passed to :meth:`correct`.

    Example::

        corrector = RuntimeCorrector(est, BoxInvariantSet(lo, hi))
        out = corrector.correct(y, context=x_known)   # out.y_hat (B, 3), out.fallback (B,)
    """

    def __init__(
        self,
        contract: Contract,
        invariant_set: InvariantSet,
        risk: RiskFunction | None = None,
        *,
        state_names: Sequence[str] = STATE_NAMES,
        candidates: Literal["hull", "samples"] = "hull",
        fallback: Fallback = "riskiest",
        observe: Callable[[FloatArray], FloatArray] = observation_from_state,
        calibrated: bool = True,
    ) -> None:
        self.contract = contract
        self.invariant_set = invariant_set
        self.risk = risk if risk is not None else RiskFunction.paper()
        self.state_names = tuple(state_names)
        if self.risk.dim != len(self.state_names):
            raise ConfigError(
                f"risk function has {self.risk.dim} columns, the state has {len(self.state_names)}"
            )
        missing = [c for c in contract.x_names if c not in self.state_names]
        if missing:
            raise ConfigError(
                f"contract columns {missing} are not state columns {list(self.state_names)}"
            )
        if candidates not in ("hull", "samples"):
            raise ConfigError(f"candidates must be 'hull' or 'samples', got {candidates!r}")
        if fallback not in ("riskiest", "observation"):
            raise ConfigError(f"fallback must be 'riskiest' or 'observation', got {fallback!r}")
        cols = [self.state_names.index(c) for c in contract.x_names]
        self.full = len(set(cols)) == len(self.state_names)
        run = cols == list(range(cols[0], cols[0] + len(cols)))
        self.cols: np.ndarray | slice = (
            slice(cols[0], cols[0] + len(cols)) if run else np.asarray(cols, dtype=np.int64)
        )
        self.candidates = candidates
        self.fallback = fallback
        self.observe = observe
        self.calibrated = calibrated
        self._box = invariant_set if isinstance(invariant_set, BoxInvariantSet) else None

    def candidate_states(self, pset: SampleSet, context: FloatArray | None) -> FloatArray:
        """``(B, M, S)`` full-state candidates from a predicted set and the context state."""
        b, n, _ = pset.samples.shape
        s = len(self.state_names)
        extra = 0 if self.candidates == "samples" else (2 if self._box is not None else 1)
        if self.full:
            base = np.empty((b, s))
        elif context is None:
            raise ConfigError(
                "the contract covers only "
                f"{list(pset.names)}; pass context= states for the other columns"
            )
        else:
            base = np.asarray(context, dtype=np.float64)
            if base.shape != (b, s):
                raise ConfigError(f"context must have shape {(b, s)}, got {base.shape}")
        cand = np.empty((b, n + extra, s))
        cand[...] = base[:, None, :]
        cols = self.cols
        cand[:, :n, cols] = pset.samples
        if extra:
            lo = base.copy()
            hi = base.copy()
            lo[:, cols] = pset.lower
            hi[:, cols] = pset.upper
            mid = base.copy()
            mid[:, cols] = np.median(pset.samples, axis=1)
            cand[:, n] = self.risk.riskiest_point(lo, hi, centre=mid)
            if self._box is not None:
                clo = np.maximum(lo, self._box.lower)
                chi = np.minimum(hi, self._box.upper)
                ok = np.all(clo <= chi, axis=1)
                corner = self.risk.riskiest_point(clo, chi, centre=mid)
                cand[:, n + 1] = np.where(ok[:, None], corner, cand[:, n])
        return cand

    def choose(self, pset: SampleSet, context: FloatArray | None = None) -> Correction:
        """``C_J`` on a set already predicted (no ``y_hat``, no ``set``): for callers that
        change the set before choosing (the monitor) or need the choice beside another one."""
        cand = self.candidate_states(pset, context)
        valid = None
        if pset.quantile < 0.0:  # a shrunk hull: drop samples now outside it, and empty boxes
            n = pset.n_samples
            valid = np.ones(cand.shape[:2], dtype=bool)
            valid[:, :n] = pset.sample_inside()
            valid[:, n:] = np.all(pset.lower <= pset.upper, axis=1)[:, None]
        return correct(cand, self.invariant_set, self.risk, self.fallback, valid)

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
        y = np.asarray(y, dtype=np.float64)
        out = self.choose(pset, context)
        y_hat = np.asarray(self.observe(out.x_hat), dtype=np.float64)
        if self.fallback == "observation" and out.fallback.any():
            # the contract may read more columns than the observation (filter features)
            y_hat = np.where(out.fallback[:, None], y[:, : y_hat.shape[1]], y_hat)
        return Correction(
            out.x_hat, out.risk, out.index, out.n_inside, out.fallback, y_hat, set=pset
        )

    def __call__(self, y: FloatArray, context: FloatArray | None = None) -> FloatArray:
        """``(B, dy) -> (B, dy)`` corrected observations."""
        res = self.correct(y, context)
        assert res.y_hat is not None
        return res.y_hat
