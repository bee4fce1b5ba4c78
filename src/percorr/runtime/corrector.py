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
from percorr.runtime.invariant import BoxInvariantSet, InvariantSet, check_invariant_set
from percorr.runtime.risk import RiskFunction
from percorr.runtime.system import SystemSpec, resolve_system
from percorr.types import STATE_NAMES, BoolArray, FloatArray, IntArray, observation_from_state

__all__ = [
    "Contract",
    "Correction",
    "RuntimeCorrector",
    "check_context",
    "check_observe",
    "check_risk",
    "correct",
    "sample_median",
]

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


def sample_median(samples: FloatArray) -> FloatArray:
    """``(B, N, D) -> (B, D)``: ``np.median(samples, axis=1)`` to the bit, by one partition
    (about 5 us for one set of 100 samples, np.median's general path about 24 us).

    numpy's median is the mean of the middle value(s), a sum that starts from 0.0, so a median
    of negative zeros is +0.0: the ``+ 0.0`` below does the same; halving is exact either way.
    ``np.median`` itself when ``N`` is 0 or a sample is NaN."""
    n = samples.shape[1]
    if n == 0 or np.isnan(samples).any():
        return np.asarray(np.median(samples, axis=1))
    k = n // 2
    if n % 2:
        return np.partition(samples, k, axis=1)[:, k] + 0.0
    part = np.partition(samples, (k - 1, k), axis=1)
    return 0.5 * (part[:, k - 1] + part[:, k] + 0.0)


def check_risk(risk: object, state_names: Sequence[str]) -> None:
    """Raise :class:`ConfigError` unless ``risk`` maps ``(B, M, S)`` states of the layout
    ``state_names`` to ``(B, M)`` values (a ``dim`` attribute, if present, must be ``S``)."""
    s = len(tuple(state_names))
    dim = getattr(risk, "dim", None)
    if dim is not None and dim != s:
        raise ConfigError(
            f"the risk function reads {dim} columns, the state has {s} "
            f"({', '.join(state_names)}): build J over the full state, e.g. "
            "RiskFunction.paper(system=SystemSpec(...)) for your layout"
        )
    if not callable(risk):
        raise ConfigError(f"the risk function {type(risk).__name__} is not callable")
    try:
        out = np.asarray(risk(np.zeros((1, 2, s))))
    except (ValueError, IndexError, TypeError) as exc:
        raise ConfigError(
            f"the risk function fails on (B, M, {s}) states ({', '.join(state_names)}): "
            f"{type(exc).__name__}: {exc}"
        ) from None
    if out.shape != (1, 2):
        raise ConfigError(
            f"the risk function must map (B, M, S) states to (B, M) values, got shape "
            f"{out.shape} for (1, 2, {s})"
        )


def check_observe(observe: Callable[[FloatArray], FloatArray], state_names: Sequence[str]) -> int:
    """Raise :class:`ConfigError` unless ``observe`` (``h*``) maps ``(B, S)`` states to
    ``(B, dy)`` observations; returns ``dy``."""
    s = len(tuple(state_names))
    try:
        out = np.asarray(observe(np.zeros((2, s))), dtype=np.float64)
    except (ValueError, IndexError, TypeError) as exc:
        raise ConfigError(
            f"observe= (h*) fails on (B, {s}) states of the columns ({', '.join(state_names)}): "
            f"{type(exc).__name__}: {exc}. The default h* is percorr's ACC observer over 7 "
            "columns; pass observe= for your layout (e.g. SystemSpec(...).observe, or a function "
            "picking the columns your controller reads)"
        ) from None
    if out.ndim != 2 or out.shape[0] != 2:
        raise ConfigError(
            f"observe= (h*) must map (B, S) states to (B, dy) observations, got shape "
            f"{out.shape} for B = 2"
        )
    return int(out.shape[1])


def check_context(
    context: FloatArray | None,
    batch: int,
    state_names: Sequence[str],
    needed: Sequence[int],
    covered: Sequence[str],
) -> FloatArray:
    """The context as a ``(B, S)`` float array, or :class:`ConfigError` saying what to pass.

    ``needed``: the columns the corrector reads from the context (those the contract does not
    predict); NaN or infinity there is an error (every candidate would fall outside ``R``).
    """
    names = tuple(state_names)
    s = len(names)
    if context is None:
        raise ConfigError(
            f"the contract covers only {list(covered)}; pass context= (B, {s}) states for the "
            f"other columns {[names[i] for i in needed]} (what the car knows: odometry, its "
            "own estimates; never the true state)"
        )
    base = np.asarray(context, dtype=np.float64)
    if base.shape != (batch, s):
        raise ConfigError(
            f"context must have shape {(batch, s)} (one row per observation, one column per "
            f"state column {list(names)}), got {base.shape}"
        )
    if needed:
        part = base[:, list(needed)]
        bad = ~np.isfinite(part)
        if bad.any():
            cols = sorted({names[needed[int(j)]] for j in np.nonzero(bad.any(axis=0))[0]})
            rows = int(bad.any(axis=1).sum())
            raise ConfigError(
                f"context holds NaN or infinity in the column(s) {cols} ({rows} row(s)); R and J "
                "read every state column the contract does not predict, so each such row would "
                "fall back: pass the car's own value there (or any finite value for a column "
                "R and J ignore)"
            )
    return base


class RuntimeCorrector:
    """``y -> y_hat = h*(C_J(M^-1(y)))`` for a contract, an invariant set and a risk function.

    Args:
        contract: any :class:`Contract` (a fitted estimator or an exact contract).
        invariant_set: ``R`` over the full state (``S = len(state_names)`` columns).
        risk: ``J`` over the full state (default: the paper's for the system,
            :meth:`RiskFunction.paper`; see its warning).
        system: the layout and constants (:class:`~percorr.runtime.system.SystemSpec` or a
            preset name); gives the defaults of ``state_names``, ``observe`` and ``risk``.
            Without it the defaults are the ``"acc"`` preset's, and a ``state_names`` other
            than the ACC's needs ``risk=`` and ``observe=`` (a :class:`ConfigError` says so).
        state_names: names of the full state columns (default: the system's); the contract's
            ``x_names`` must be among them.
        candidates: ``"hull"`` (samples + riskiest box points, default) or ``"samples"``.
        fallback: ``"riskiest"`` or ``"observation"``.
        observe: the perfect observer ``h*`` mapping ``(B, S)`` states to observations
            (default: the system's).
        calibrated: use the conformally calibrated set (estimators only).

    State columns the contract does not cover (e.g. ego speed from odometry) are taken from the
    ``context`` state passed to :meth:`correct`: ``(B, S)``, finite in those columns.

    Checked when built (each a :class:`ConfigError` that says what to pass): the contract's
    columns are state columns, ``R`` takes ``(N, S)`` states (:func:`check_invariant_set`),
    ``J`` reads ``S`` columns (:func:`check_risk`), ``observe`` takes ``(B, S)`` states
    (:func:`check_observe`).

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
        system: SystemSpec | str | None = None,
        state_names: Sequence[str] | None = None,
        candidates: Literal["hull", "samples"] = "hull",
        fallback: Fallback = "riskiest",
        observe: Callable[[FloatArray], FloatArray] | None = None,
        calibrated: bool = True,
    ) -> None:
        spec = resolve_system("acc" if system is None else system)
        names = tuple(state_names) if state_names is not None else spec.state_names
        if system is None and names != STATE_NAMES:
            lacking = [a for a, v in (("risk=", risk), ("observe=", observe)) if v is None]
            if lacking:
                raise ConfigError(
                    f"the state {list(names)} is not percorr's ACC layout, so the ACC defaults "
                    f"do not apply: pass {' and '.join(lacking)} (or system=SystemSpec(...) "
                    "naming your layout and constants)"
                )
        if observe is None:
            observe = observation_from_state if spec.is_acc else spec.observe
        self.system = spec
        self.contract = contract
        self.invariant_set = invariant_set
        self.state_names = names
        missing = [c for c in contract.x_names if c not in self.state_names]
        if missing:
            raise ConfigError(
                f"contract columns {missing} are not state columns {list(self.state_names)} "
                "(pass state_names= naming the full state)"
            )
        if risk is None:
            if names != spec.state_names:
                raise ConfigError(
                    f"no default risk for the state {list(names)}: pass risk= "
                    "(e.g. RiskFunction.paper(system=SystemSpec(state_names=...)))"
                )
            risk = RiskFunction.paper(system=spec)
        self.risk = risk
        check_risk(self.risk, self.state_names)
        check_invariant_set(invariant_set, self.state_names)
        check_observe(observe, self.state_names)
        if candidates not in ("hull", "samples"):
            raise ConfigError(f"candidates must be 'hull' or 'samples', got {candidates!r}")
        if candidates == "hull" and not callable(getattr(self.risk, "riskiest_point", None)):
            raise ConfigError(
                f"candidates='hull' needs a risk with riskiest_point() (a RiskFunction); "
                f"{type(self.risk).__name__} has none: pass candidates='samples'"
            )
        if fallback not in ("riskiest", "observation"):
            raise ConfigError(f"fallback must be 'riskiest' or 'observation', got {fallback!r}")
        cols = [self.state_names.index(c) for c in contract.x_names]
        self._needed = [i for i in range(len(self.state_names)) if i not in set(cols)]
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
        else:
            base = check_context(context, b, self.state_names, self._needed, pset.names)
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
            mid[:, cols] = sample_median(pset.samples)
            if self._box is None:
                cand[:, n] = self.risk.riskiest_point(lo, hi, centre=mid)
            else:
                clo = np.maximum(lo, self._box.lower)
                chi = np.minimum(hi, self._box.upper)
                ok = np.asarray((clo <= chi).all(axis=1))
                # the set's riskiest point and the one of its part inside the box, in one call
                # (row by row the same values as two calls)
                both = self.risk.riskiest_point(
                    np.concatenate([lo, clo]),
                    np.concatenate([hi, chi]),
                    centre=np.concatenate([mid, mid]),
                )
                cand[:, n] = both[:b]
                cand[:, n + 1] = np.where(ok[:, None], both[b:], cand[:, n])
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
