"""The paper's tables and the experiment's summary, built from saved evaluation results.

* Table I: safety per scenario, rows weather x controller, per track an ``h`` and an ``M^-1``
  (corrected) column; ``✓`` where the run finished safely, ``✗`` otherwise.
* Table II: the increase of the time to finish with correction over the time with ``h*``, in
  percent; ``✗`` where the corrected run did not finish safely.
* The summary: how many scenarios ``h`` alone fails, how many of them the correction recovers,
  regressions (safe with ``h``, unsafe corrected), the mean time increase over the recovered
  ones, and for every scenario the correction does not recover, when its true state first left
  the predicted set and how long that was before the violation.

Everything here reads :class:`~percorr.experiment.evaluate.ScenarioResult` rows (as written to
and read back from ``results.csv``), so the tables can be rebuilt without rerunning.

Runs of several seeds: rows are paired by ``(scenario, seed)`` (a perfect-observer run of one
seed pairs with every seed: h* draws no noise). Table I shows the paper's ✓/✗ for the first
seed and, beside it, in how many seeds the run finished safely; Table II and the summary's
top-level numbers are the first seed's, and the summary's ``over_seeds`` holds the means over
seeds with intervals and every scenario's recovery rate
(:func:`~percorr.experiment.over_seeds.seed_summary`).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from percorr.errors import ConfigError
from percorr.experiment.evaluate import ScenarioResult

__all__ = [
    "PAPER_SUMMARY",
    "Comparison",
    "compare",
    "summary",
    "table1",
    "table2",
    "write_table",
]

OK, FAIL = "✓", "✗"

# The paper's figures for the same quantities (Section VII), printed beside ours.
PAPER_SUMMARY: dict[str, float] = {
    "scenarios": 54,
    "unsafe_with_h": 45,
    "recovered": 33,
    "regressions": 0,
    "mean_time_increase_pct": 2.8,
    "conformance_test_weathers": 0.912,
}


@dataclass(frozen=True)
class Comparison:
    """The three runs of one scenario: with ``h*``, with ``h`` and with ``h`` corrected."""

    perfect: ScenarioResult
    learned: ScenarioResult
    corrected: ScenarioResult

    @property
    def name(self) -> str:
        return self.perfect.scenario

    @property
    def seed(self) -> int:
        return self.corrected.seed

    @property
    def time_increase_pct(self) -> float:
        """Percent increase of the corrected time to finish over ``h*``'s (NaN unless both)."""
        ok = self.corrected.finished and self.perfect.finished
        if not ok:
            return math.nan
        return 100.0 * (self.corrected.time_to_finish / self.perfect.time_to_finish - 1.0)


def compare(
    perfect: Sequence[ScenarioResult],
    learned: Sequence[ScenarioResult],
    corrected: Sequence[ScenarioResult],
) -> list[Comparison]:
    """Pair the rows of the three runs by scenario and seed, seed by seed in the corrected
    run's order of seeds and the perfect run's order of scenarios. A perfect run of one seed
    pairs with every seed."""
    by_l = {(r.scenario, r.seed): r for r in learned}
    by_c = {(r.scenario, r.seed): r for r in corrected}
    by_p = {(r.scenario, r.seed): r for r in perfect}
    names = list(dict.fromkeys(r.scenario for r in perfect))
    seeds = list(dict.fromkeys(r.seed for r in corrected))
    one_perfect = len(by_p) == len(names)
    keys = [(n, s) for s in seeds for n in names]
    missing = [
        f"{n} (seed {s})"
        for n, s in keys
        if (n, s) not in by_l or (n, s) not in by_c or (not one_perfect and (n, s) not in by_p)
    ]
    if missing or len(by_l) != len(keys) or len(by_c) != len(keys):
        raise ConfigError(
            "the three runs must cover the same scenarios and seeds"
            + (f"; missing: {', '.join(missing[:5])}" if missing else "")
        )
    first = {r.scenario: r for r in perfect}
    return [
        Comparison(
            by_p.get((n, s), first[n]) if not one_perfect else first[n], by_l[n, s], by_c[n, s]
        )
        for n, s in keys
    ]


def _grid(rows: Sequence[Comparison]) -> tuple[list[str], list[tuple[str, str]]]:
    tracks: list[str] = []
    cells: list[tuple[str, str]] = []
    for c in rows:
        r = c.perfect
        if r.track not in tracks:
            tracks.append(r.track)
        if (r.weather, r.controller) not in cells:
            cells.append((r.weather, r.controller))
    weathers = list(dict.fromkeys(w for w, _ in cells))
    return tracks, sorted(cells, key=lambda wc: (weathers.index(wc[0]), wc[1]))


def _first_seed(rows: Sequence[Comparison]) -> list[Comparison]:
    seeds = list(dict.fromkeys(c.seed for c in rows))
    return [c for c in rows if c.seed == seeds[0]] if seeds else []


def _lookup(rows: Sequence[Comparison]) -> dict[tuple[str, str, str], Comparison]:
    return {(c.perfect.track, c.perfect.weather, c.perfect.controller): c for c in rows}


def _mark(r: ScenarioResult) -> str:
    return OK if r.safe and r.finished else FAIL


def table1(rows: Sequence[Comparison]) -> tuple[list[str], list[list[str]]]:
    """Header and body of Table I (``-`` where a track/weather/controller cell has no run).

    With several seeds every cell is the first seed's mark and, after it, the seeds in which
    the run finished safely, e.g. ``✓ 4/5``."""
    seeds = list(dict.fromkeys(c.seed for c in rows))
    tracks, cells = _grid(rows)
    by = _lookup(_first_seed(rows))
    runs: dict[tuple[str, str, str], list[Comparison]] = {}
    for c in rows:
        runs.setdefault((c.perfect.track, c.perfect.weather, c.perfect.controller), []).append(c)

    def cell(key: tuple[str, str, str], which: str) -> str:
        mark = _mark(getattr(by[key], which))
        if len(seeds) < 2:
            return mark
        ok = sum(getattr(c, which).safe and getattr(c, which).finished for c in runs[key])
        return f"{mark} {ok}/{len(runs[key])}"

    header = ["weather", "controller"] + [f"{t} {k}" for t in tracks for k in ("h", "M^-1")]
    body = []
    for w, ctrl in cells:
        line = [w, ctrl]
        for t in tracks:
            key = (t, w, ctrl)
            line += [cell(key, "learned"), cell(key, "corrected")] if key in by else ["-", "-"]
        body.append(line)
    return header, body


def table2(rows: Sequence[Comparison]) -> tuple[list[str], list[list[str]]]:
    """Header and body of Table II: ``+x.x%`` per scenario, ``✗`` where correction failed
    (the first seed's runs)."""
    tracks, cells = _grid(rows)
    by = _lookup(_first_seed(rows))
    header = ["weather", "controller", *tracks]
    body = []
    for w, ctrl in cells:
        line = [w, ctrl]
        for t in tracks:
            c = by.get((t, w, ctrl))
            if c is None:
                line.append("-")
            elif not (c.corrected.safe and c.corrected.finished):
                line.append(FAIL)
            else:
                line.append(f"{c.time_increase_pct:+.1f}%")
        body.append(line)
    return header, body


def _mean(values: Sequence[float]) -> float:
    vals = [v for v in values if not math.isnan(v)]
    return float(sum(vals) / len(vals)) if vals else math.nan


def summary(
    rows: Sequence[Comparison], conformance: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """The experiment's headline numbers (see the module docstring), JSON-ready.

    ``conformance`` (optional) is merged in under ``"conformance"`` (e.g. the coverage of the
    contract on data collected in the test weathers). The top-level numbers are the first
    seed's; ``over_seeds`` summarises every seed
    (:func:`~percorr.experiment.over_seeds.seed_summary`).
    """
    from percorr.experiment.over_seeds import seed_summary

    everything = rows
    rows = _first_seed(rows)

    def good(r: ScenarioResult) -> bool:
        return r.safe and r.finished

    unsafe_h = [c for c in rows if not good(c.learned)]
    recovered = [c for c in unsafe_h if good(c.corrected)]
    regressions = [c for c in rows if good(c.learned) and not good(c.corrected)]
    corrected_ok = [c for c in rows if good(c.corrected)]
    unrecovered: list[dict[str, Any]] = []
    for c in unsafe_h:
        if good(c.corrected):
            continue
        r = c.corrected
        miss = r.first_set_miss
        violation_time = r.end_time if r.violation != "timeout" else math.nan
        lead = violation_time - miss if not math.isnan(miss) else math.nan
        unrecovered.append(
            {
                "scenario": c.name,
                "violation": r.violation,
                "violation_time": violation_time,
                "first_set_miss": miss,
                "miss_before_violation_s": lead,
                "set_coverage": r.set_coverage,
                "set_miss_last_1s": r.set_miss_last_1s,
                "fallback_rate": r.fallback_rate,
            }
        )
    unrec_rows = [c for c in unsafe_h if not good(c.corrected)]
    missed_first = [
        u for u in unrecovered if not math.isnan(u["first_set_miss"]) and u["violation"] != "none"
    ]
    out: dict[str, Any] = {
        "scenarios": len(rows),
        "safe_with_perfect": sum(good(c.perfect) for c in rows),
        "unsafe_with_h": len(unsafe_h),
        "recovered": len(recovered),
        "recovered_share": len(recovered) / len(unsafe_h) if unsafe_h else math.nan,
        "regressions": len(regressions),
        "regression_scenarios": [c.name for c in regressions],
        "safe_corrected": len(corrected_ok),
        "mean_time_increase_pct": _mean([c.time_increase_pct for c in recovered]),
        "mean_time_increase_pct_all_safe": _mean([c.time_increase_pct for c in corrected_ok]),
        "mean_time_increase_pct_by_weather": {
            w: _mean([c.time_increase_pct for c in corrected_ok if c.perfect.weather == w])
            for w in dict.fromkeys(c.perfect.weather for c in rows)
        },
        "mean_set_coverage_corrected": _mean([c.corrected.set_coverage for c in rows]),
        "mean_fallback_rate_corrected": _mean([c.corrected.fallback_rate for c in rows]),
        "unrecovered": unrecovered,
        "unrecovered_with_set_miss_before_violation": len(missed_first),
        # Does non-conformance explain the failures? The share of steps whose true state lay
        # outside the set, over whole runs and over the last second, unrecovered vs recovered.
        "set_coverage_unrecovered": _mean([c.corrected.set_coverage for c in unrec_rows]),
        "set_coverage_recovered": _mean([c.corrected.set_coverage for c in recovered]),
        "set_miss_last_1s_unrecovered": _mean([c.corrected.set_miss_last_1s for c in unrec_rows]),
        "set_miss_last_1s_recovered": _mean([c.corrected.set_miss_last_1s for c in recovered]),
        "paper": dict(PAPER_SUMMARY),
        "over_seeds": seed_summary(everything),
    }
    if conformance is not None:
        out["conformance"] = dict(conformance)
    return out


def markdown(header: Sequence[str], body: Sequence[Sequence[str]]) -> str:
    """A GitHub-flavoured markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in body]
    return "\n".join(lines) + "\n"


def write_table(
    header: Sequence[str], body: Sequence[Sequence[str]], stem: str | Path
) -> tuple[Path, Path]:
    """Write ``stem.md`` and ``stem.csv``; returns both paths."""
    base = Path(stem)
    base.parent.mkdir(parents=True, exist_ok=True)
    md = base.with_suffix(".md")
    md.write_text(markdown(header, body), encoding="utf-8")
    path_csv = base.with_suffix(".csv")
    with path_csv.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(body)
    return md, path_csv
