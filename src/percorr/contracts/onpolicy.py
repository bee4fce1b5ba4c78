"""Data from the loop that is deployed: collect pairs while the corrected loop drives, refit,
repeat.

A contract fitted on pairs logged by a data-collection policy (the controller on the true state,
with some excitation) is calibrated for the states that policy visits. The corrected loop drives
differently: it acts on the riskiest state of each set, so it brakes earlier, steers towards
other offsets, and reaches states the data policy rarely saw. Coverage measured on the held-out
pairs of D says nothing about those states, and in closed loop it can fall far below the target.

:func:`on_policy_rounds` closes the gap the simple way (as DAgger does for imitation):

1. fit a contract on the initial data ``D_0`` (round 0);
2. round ``r = 1 .. R``: deploy the corrected loop with the contract of round ``r - 1``, log the
   pairs ``(y, x)`` it visits (``deploy``), **measure that contract's coverage on them** (the
   closed-loop coverage of the contract that was driving), add them to the data and refit;
3. deploy the last contract once more and measure its closed-loop coverage.

Every coverage is measured on pairs of the loop the measured contract drove, before they enter
any fit. With groups (episodes) on the deployed pairs, each record has a cluster-bootstrap
interval beside the Clopper-Pearson one. The callables hold everything system-specific:
``deploy(contract, round)`` runs the user's loop and returns a
:class:`~percorr.contracts.dataset.PairDataset` with groups; ``fit(data, round)`` fits and
calibrates (e.g. :func:`~percorr.contracts.fitting.fit_on_split` on an episode-wise split) and
returns the contract or a :class:`~percorr.contracts.fitting.FittedContract`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from percorr.contracts.conformal import clopper_pearson, cluster_bootstrap
from percorr.contracts.dataset import PairDataset
from percorr.contracts.sets import Contract
from percorr.errors import ConfigError

__all__ = ["CoverageRecord", "RoundRecord", "closed_loop_coverage", "on_policy_rounds"]


@dataclass(frozen=True)
class CoverageRecord:
    """Coverage of a contract on pairs: ``k / n``, Clopper-Pearson 95 %, and the
    cluster-bootstrap 95 % interval over the groups (``None`` without groups), per column too."""

    n: int
    k: int
    coverage: float
    ci_low: float
    ci_high: float
    groups: int | None
    cluster_low: float | None
    cluster_high: float | None
    per_column: dict[str, float]

    def as_dict(self) -> dict[str, Any]:
        return {
            "n": self.n,
            "k": self.k,
            "coverage": self.coverage,
            "ci95": [self.ci_low, self.ci_high],
            "groups": self.groups,
            "ci95_cluster_bootstrap": (
                None if self.cluster_low is None else [self.cluster_low, self.cluster_high]
            ),
            "per_column": dict(self.per_column),
        }

    def text(self) -> str:
        """``0.912 [0.893, 0.929], episodes [0.87, 0.95]``."""
        out = f"{self.coverage:.3f} [{self.ci_low:.3f}, {self.ci_high:.3f}]"
        if self.cluster_low is not None and self.cluster_high is not None:
            out += f", episodes [{self.cluster_low:.3f}, {self.cluster_high:.3f}]"
        return out


def closed_loop_coverage(
    contract: Contract, pairs: PairDataset, *, calibrated: bool = True
) -> CoverageRecord:
    """How often the true states of ``pairs`` lie in the contract's sets for their ``y``."""
    part = pairs.select_state(contract.x_names)
    pset = contract.predict_set(part.Y, calibrated=calibrated)
    inside = (pset.lower <= part.X) & (pset.upper >= part.X)
    joint = np.asarray(inside.all(axis=1), dtype=bool)
    n, k = int(joint.size), int(joint.sum())
    lo, hi = clopper_pearson(k, n)
    c_lo = c_hi = None
    groups = None
    if part.groups is not None and part.n_groups >= 2:
        c_lo, c_hi = cluster_bootstrap(joint, part.groups)
        groups = part.n_groups
    per = {c: float(v) for c, v in zip(part.x_names, inside.mean(axis=0), strict=True)}
    return CoverageRecord(n, k, k / n, lo, hi, groups, c_lo, c_hi, per)


@dataclass(frozen=True)
class RoundRecord:
    """One round (module docstring).

    Attributes:
        round: ``r``; the contract measured is the one fitted in round ``r - 1``.
        closed_loop: its coverage on the pairs of the loop it drove in this round.
        pairs, episodes: what this round's deployed loop logged.
        data_pairs: pairs the next contract is fitted on (``None`` after the last fit).
        heldout: the held-out coverage the fit of round ``r - 1`` reported (if it did).
    """

    round: int
    closed_loop: CoverageRecord
    pairs: int
    episodes: int
    data_pairs: int | None
    heldout: dict[str, Any] | None

    def as_dict(self) -> dict[str, Any]:
        return {
            "round": self.round,
            "closed_loop": self.closed_loop.as_dict(),
            "pairs": self.pairs,
            "episodes": self.episodes,
            "data_pairs": self.data_pairs,
            "heldout": self.heldout,
        }


def _contract_of(fitted: Any) -> tuple[Contract, dict[str, Any] | None]:
    """A contract, or a FittedContract's estimator and its held-out coverage."""
    est = getattr(fitted, "estimator", None)
    if est is None:
        return fitted, None
    rep = fitted.heldout
    held: dict[str, Any] = {
        "n": rep.n,
        "coverage": rep.coverage,
        "ci95": [rep.ci_low, rep.ci_high],
    }
    ci = getattr(fitted, "heldout_cluster_ci", None)
    if ci is not None:
        held["ci95_cluster_bootstrap"] = list(ci)
    return est, held


def on_policy_rounds(
    initial: PairDataset,
    fit: Callable[[PairDataset, int], Any],
    deploy: Callable[[Contract, int], PairDataset],
    rounds: int,
    *,
    log: Callable[[str], None] | None = None,
) -> tuple[Contract, list[RoundRecord]]:
    """Fit on ``initial``, then ``rounds`` times: deploy, measure, add the deployed pairs, refit;
    finally deploy and measure the last contract (module docstring).

    Returns the last contract and ``rounds + 1`` records (one per deployment).
    """
    if rounds < 0:
        raise ConfigError(f"rounds must be >= 0, got {rounds}")
    say = log or (lambda _m: None)
    data = initial
    contract, held = _contract_of(fit(data, 0))
    records: list[RoundRecord] = []
    for r in range(1, rounds + 2):
        pairs = deploy(contract, r)
        if len(pairs) == 0:
            raise ConfigError(f"round {r}: the deployed loop logged no pairs")
        cov = closed_loop_coverage(contract, pairs)
        last = r == rounds + 1
        if not last:
            data = data.concat(pairs) if data.groups is not None else _concat_plain(data, pairs)
        records.append(
            RoundRecord(
                r,
                cov,
                len(pairs),
                pairs.n_groups,
                None if last else len(data),
                held,
            )
        )
        say(
            f"round {r}: the contract of round {r - 1} covered {cov.text()} of the "
            f"{len(pairs)} pairs of its own loop"
        )
        if not last:
            contract, held = _contract_of(fit(data, r))
    return contract, records


def _concat_plain(a: PairDataset, b: PairDataset) -> PairDataset:
    """Concatenate when ``a`` has no groups (``b``'s are dropped)."""
    return a.concat(b.with_groups(None))
