"""Headlines over seeds: means with intervals, per-scenario rates, and paired tests.

A run of the grid is one draw of each scenario's random streams (render noise); another seed is
another draw. Over ``S`` seeds:

* a count (recovered, regressions, safe) is reported as its mean over seeds with a 95 %
  Student-t interval, ``mean +- t(0.975, S - 1) s / sqrt(S)`` (``s`` the standard deviation of
  the per-seed counts; no interval for one seed);
* each scenario's recovery rate is the share of its seeds in which h failed and the correction
  finished safely;
* two correctors or contracts are compared on the same ``(scenario, seed)`` pairs with
  McNemar's exact test: of the pairs where exactly one of the two finished safely, how many
  favour each; under "no difference" each such pair is a fair coin, and the two-sided binomial
  p-value says how surprising the split is (:func:`mcnemar`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from percorr.errors import ConfigError
from percorr.experiment.evaluate import ScenarioResult

__all__ = ["good", "interval_text", "mcnemar", "mean_interval", "paired", "seed_summary"]


def good(r: ScenarioResult) -> bool:
    """Finished safely (the ✓ of Table I)."""
    return r.safe and r.finished


def mean_interval(values: Sequence[float], confidence: float = 0.95) -> dict[str, float]:
    """``{"mean", "low", "high", "n"}``: the mean of ``values`` with a Student-t interval
    (``low = high = NaN`` for fewer than two values)."""
    from scipy import stats

    vals = [float(v) for v in values if not math.isnan(float(v))]
    n = len(vals)
    if n == 0:
        return {"mean": math.nan, "low": math.nan, "high": math.nan, "n": 0}
    mean = sum(vals) / n
    if n < 2:
        return {"mean": mean, "low": math.nan, "high": math.nan, "n": n}
    sd = math.sqrt(sum((v - mean) ** 2 for v in vals) / (n - 1))
    half = float(stats.t.ppf(0.5 + confidence / 2.0, n - 1)) * sd / math.sqrt(n)
    return {"mean": mean, "low": mean - half, "high": mean + half, "n": n}


def mcnemar(a_ok: Sequence[bool], b_ok: Sequence[bool]) -> dict[str, float]:
    """McNemar's exact test of two methods on the same pairs (module docstring).

    Returns ``pairs``, ``a_only`` (pairs where only A finished safely), ``b_only`` and the
    two-sided ``p_value`` (1 when no pair is discordant).
    """
    from scipy import stats

    if len(a_ok) != len(b_ok):
        raise ConfigError("a paired test needs the same pairs for both methods")
    a_only = sum(bool(a) and not bool(b) for a, b in zip(a_ok, b_ok, strict=True))
    b_only = sum(bool(b) and not bool(a) for a, b in zip(a_ok, b_ok, strict=True))
    n = a_only + b_only
    p = 1.0 if n == 0 else float(stats.binomtest(a_only, n, 0.5).pvalue)
    return {"pairs": len(a_ok), "a_only": a_only, "b_only": b_only, "p_value": p}


def paired(a: Sequence[ScenarioResult], b: Sequence[ScenarioResult]) -> dict[str, float]:
    """:func:`mcnemar` of two runs' rows, paired by ``(scenario, seed)``."""
    by_b = {(r.scenario, r.seed): r for r in b}
    keys = [(r.scenario, r.seed) for r in a]
    missing = [k for k in keys if k not in by_b]
    if missing or len(by_b) != len(keys):
        raise ConfigError("the two runs must hold the same (scenario, seed) pairs")
    return mcnemar([good(r) for r in a], [good(by_b[k]) for k in keys])


def seed_summary(rows: Sequence[Any]) -> dict[str, Any]:
    """Per-seed counts, their means with intervals and each scenario's recovery rate, from
    :class:`~percorr.experiment.tables.Comparison` rows of one or several seeds."""
    seeds = list(dict.fromkeys(c.seed for c in rows))
    per_seed: dict[int, dict[str, float]] = {}
    for s in seeds:
        cs = [c for c in rows if c.seed == s]
        unsafe = [c for c in cs if not good(c.learned)]
        recovered = [c for c in unsafe if good(c.corrected)]
        times = [c.time_increase_pct for c in recovered]
        times = [t for t in times if not math.isnan(t)]
        per_seed[s] = {
            "scenarios": len(cs),
            "unsafe_with_h": len(unsafe),
            "recovered": len(recovered),
            "regressions": sum(good(c.learned) and not good(c.corrected) for c in cs),
            "safe_corrected": sum(good(c.corrected) for c in cs),
            "mean_time_increase_pct": sum(times) / len(times) if times else math.nan,
        }
    keys = ("unsafe_with_h", "recovered", "regressions", "safe_corrected", "mean_time_increase_pct")
    rates: dict[str, dict[str, float]] = {}
    for name in dict.fromkeys(c.name for c in rows):
        cs = [c for c in rows if c.name == name]
        failed = [c for c in cs if not good(c.learned)]
        rates[name] = {
            "seeds": len(cs),
            "h_failed": len(failed),
            "recovered": sum(good(c.corrected) for c in failed),
            "recovery_rate": (
                sum(good(c.corrected) for c in failed) / len(failed) if failed else math.nan
            ),
            "safe_corrected_rate": sum(good(c.corrected) for c in cs) / len(cs),
        }
    return {
        "seeds": seeds,
        "per_seed": {str(s): v for s, v in per_seed.items()},
        **{k: mean_interval([per_seed[s][k] for s in seeds]) for k in keys},
        "regressions_max": max((per_seed[s]["regressions"] for s in seeds), default=0),
        "scenarios": rates,
    }


def interval_text(m: Mapping[str, float | None], digits: int = 1) -> str:
    """``"28.4 [26.1, 30.7]"`` (the mean alone for one seed; ``–`` for no value). Reads a
    :func:`mean_interval` or its JSON form (NaN written as ``null``)."""

    def value(key: str) -> float:
        v = m.get(key)
        return math.nan if v is None else float(v)

    mean, low, high = value("mean"), value("low"), value("high")
    if math.isnan(mean):
        return "–"
    if math.isnan(low):
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"
