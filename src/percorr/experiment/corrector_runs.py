"""Runs of the corrected loop per corrector choice, and their side-by-side comparison.

:func:`run_corrector` evaluates scenarios (default: the 54-scenario grid) with one choice of
:func:`~percorr.experiment.loops.make_corrected_loop` and writes, like
:func:`percorr.experiment.stages.run_observer`, ``evaluate/<label>/results.csv`` and
``traces.npz``, plus ``corrector.csv`` (monitor, false-alarm and safe-action rates per
scenario). :func:`corrector_comparison` builds the side-by-side table of several such runs.
The development grid (:func:`development_grid`) holds the same tracks and controllers in
contract weathers, where design choices are compared.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np

from percorr.contracts.sets import Contract
from percorr.experiment.evaluate import (
    ScenarioResult,
    evaluate,
    read_results,
    write_results_csv,
)
from percorr.experiment.loops import CORRECTORS, make_corrected_loop
from percorr.experiment.runner import EpisodeLog, log_scenes
from percorr.runtime.monitor import MonitorConfig
from percorr.runtime.robust import RobustConfig
from percorr.sim.scenario import Scenario

__all__ = [
    "BEST_CORRECTOR",
    "BEST_MONITOR",
    "COMPARISON_COLUMNS",
    "CORRECTORS",
    "DEVELOPMENT_WEATHERS",
    "corrector_comparison",
    "corrector_label",
    "development_grid",
    "ensure_reference_runs",
    "monitor_rows",
    "run_corrector",
    "write_comparison",
    "write_csv",
]

# The new configuration that recovered most on the development grid (contract weathers, not
# W1-W6; tied with the plain paper corrector, see the README), timed by the bench group beside
# the plain paper corrector: paper behind the monitor.
BEST_CORRECTOR = "paper"
BEST_MONITOR = True
# The development grid: the harshest contract weathers (fog >= 50 or night with rain), where h
# errs as in the test weathers, plus one clear one. Design choices are compared here, on weathers
# of D, never on W1-W6.
DEVELOPMENT_WEATHERS = ("CW06", "CW12", "CW15", "CW18", "CW19", "CW20", "CW01")


def development_grid(weathers: Sequence[str] = DEVELOPMENT_WEATHERS) -> list[Scenario]:
    """The grid's scenarios (tracks x controllers, the grid's lead) in contract weathers; seeds
    differ from the test grid's."""
    from percorr.experiment.grid import GRID_CONTROLLERS, GRID_TRACKS, grid_scenario

    combos = [(t, w, c) for t in GRID_TRACKS for w in weathers for c in GRID_CONTROLLERS]
    return [grid_scenario(t, w, c, seed=1000 + i) for i, (t, w, c) in enumerate(combos)]


def corrector_label(choice: str, monitor: bool = False, contract: str | None = None) -> str:
    """Folder name under ``evaluate/``: ``corrected-<choice>[-monitor][-<contract stem>]``
    (no contract suffix for the shipped default, asked for as ``default`` or by its name)."""
    from percorr.contracts.shipped import is_default_contract

    label = f"corrected-{choice}" + ("-monitor" if monitor else "")
    if not is_default_contract(contract):
        label += f"-{Path(str(contract)).stem}"
    return label


# ---------------------------------------------------------------------------------------------
# runs and reports
# ---------------------------------------------------------------------------------------------
MONITOR_COLUMNS = (
    "scenario",
    "seed",
    "weather",
    "corrector",
    "monitor",
    "steps",
    "monitor_rate",
    "monitor_lateral_rate",
    "monitor_gap_rate",
    "false_alarm_rate",
    "fallback_mode_rate",
    "outside_domain_rate",
    "outside_false_alarm_rate",
    "widened_rate",
    "false_widening_rate",
    "safe_action_rate",
    "raw_set_coverage",
)


def monitor_rows(
    scenarios: Sequence[Scenario],
    log: EpisodeLog,
    choice: str,
    monitor: bool,
    seeds: Sequence[int] | None = None,
) -> list[dict[str, Any]]:
    """Per-scenario monitor and safe-action rates from a corrected run's log.

    ``false_alarm_rate``: share of steps where the monitor fired although the true state lay in
    the new (unfiltered) set. ``raw_set_coverage``: share of steps whose true state lay in the
    new set. ``outside_domain_rate``: share of steps whose observation left the contract's input
    domain (the monitor's domain check); ``outside_false_alarm_rate``: those of them whose new
    set held the true state all the same.
    """
    ex = log.extras
    out = []
    for i, sc in enumerate(scenarios):
        run = log.running[:, i]
        n = int(run.sum())
        row: dict[str, Any] = {
            "scenario": sc.name,
            "seed": 0 if seeds is None else int(seeds[i]),
            "weather": sc.weather,
            "corrector": choice,
            "monitor": monitor,
            "steps": n,
        }
        nan = float("nan")

        def rate(key: str, *, _run: np.ndarray = run, _i: int = i, _n: int = n) -> float:
            return float(ex[key][_run, _i].mean()) if key in ex and _n else float("nan")

        x = log.x[:-1][run, i]
        if "raw_lower" in ex and n:
            lo, hi = ex["raw_lower"][run, i], ex["raw_upper"][run, i]
            inside = np.all((x >= lo) & (x <= hi), axis=1)
            fired = ex["monitor_fired"][run, i] > 0.5
            row["false_alarm_rate"] = float((fired & inside).mean())
            row["raw_set_coverage"] = float(inside.mean())
            outside = (
                ex["monitor_outside"][run, i] > 0.5
                if "monitor_outside" in ex
                else np.zeros_like(fired)
            )
            # the domain check fired though the contract's set held the true state
            row["outside_false_alarm_rate"] = float((outside & inside).mean())
            if "adapt_grow" in ex:  # adaptive inflation: how often it widened, and needlessly
                grow = ex["adapt_grow"][run, i]
                wide = np.any(grow > 0.0, axis=1)
                static = np.all((x >= lo + grow) & (x <= hi - grow), axis=1)
                row["widened_rate"] = float(wide.mean())
                row["false_widening_rate"] = float((wide & static).mean())
        else:
            row["false_alarm_rate"] = nan
            row["raw_set_coverage"] = nan
            row["outside_false_alarm_rate"] = nan
        row["monitor_rate"] = rate("monitor_fired")
        row["monitor_lateral_rate"] = rate("monitor_fired_lateral")
        row["monitor_gap_rate"] = rate("monitor_fired_gap")
        row["fallback_mode_rate"] = rate("monitor_fallback")
        row["outside_domain_rate"] = rate("monitor_outside")
        row["safe_action_rate"] = rate("fallback") if "safe_lateral" in ex else nan
        out.append(row)
    return out


def write_csv(rows: Sequence[Mapping[str, Any]], columns: Sequence[str], path: Path) -> Path:
    """Rows of plain values as CSV (floats with 4 decimals)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=list(columns))
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.4f}" if isinstance(v, float) else v) for k, v in r.items()})
    return path


def run_corrector(
    choice: str,
    out: Path,
    seed: int = 0,
    contract: str | None = None,
    monitor: bool | MonitorConfig = False,
    scenarios: Sequence[Scenario] | None = None,
    progress: bool = True,
    robust: RobustConfig = RobustConfig(),
    label: str | None = None,
    seeds: Sequence[int] | None = None,
) -> tuple[list[ScenarioResult], Path]:
    """Evaluate ``scenarios`` (default: the 54-scenario grid) with one corrector choice.

    Writes ``out/evaluate/<label>/results.csv``, ``traces.npz`` and ``corrector.csv``
    (``label`` defaults to :func:`corrector_label`); returns the rows and the path of
    ``results.csv``. ``contract`` is a ``.pt`` file or a shipped name (default: ``default``).
    ``seeds``: every scenario with each of these seeds in one batch (rows per scenario and
    seed; the traces are the first seed's); by default once with ``seed``.
    """
    from percorr.experiment.grid import scenario_grid
    from percorr.experiment.observers import DEFAULT_CONTRACT, load_contract_spec
    from percorr.experiment.traces import save_trace
    from percorr.util.progress import Progress

    chosen = list(scenarios) if scenarios is not None else scenario_grid()
    spec = contract or DEFAULT_CONTRACT
    ppc = cast(Contract, load_contract_spec(spec))
    loop = make_corrected_loop(choice, ppc, monitor=monitor, robust=robust)
    label = label or corrector_label(choice, bool(monitor), spec)
    loop.observer.name = label
    run_seeds = [int(seed)] if seeds is None else [int(s) for s in seeds]
    total = int(max(s.timeout for s in chosen) / 0.05)
    what = f"evaluate [{label}] {len(chosen)} scenarios" + (
        f" x {len(run_seeds)} seeds" if len(run_seeds) > 1 else ""
    )
    with Progress(total, what, enabled=progress) as bar:
        rows, log = evaluate(
            chosen,
            loop.observer,
            loop.make_controller,
            on_step=lambda i, n: bar.update(i, f"{n} running"),
            seeds=run_seeds,
        )
    folder = out / "evaluate" / label
    path = write_results_csv(rows, folder / "results.csv")
    save_trace(
        log_scenes(log, slice(0, len(chosen))), [s.name for s in chosen], folder / "traces.npz"
    )
    batch = [sc for _ in run_seeds for sc in chosen]
    per_scene = [s for s in run_seeds for _ in chosen]
    write_csv(
        monitor_rows(batch, log, choice, bool(monitor), per_scene),
        MONITOR_COLUMNS,
        folder / "corrector.csv",
    )
    return rows, path


def ensure_reference_runs(
    out: Path,
    scenarios: Sequence[Scenario],
    seed: int = 0,
    progress: bool = True,
    seeds: Sequence[int] | None = None,
) -> None:
    """Run ``perfect`` (once, h* draws no noise) and ``learned`` (with every seed) on
    ``scenarios`` into ``out/evaluate/`` unless results for exactly these scenarios and seeds
    are there already (the comparison needs both)."""
    from percorr.experiment.evaluate import evaluate_batch
    from percorr.experiment.observers import make_observer

    run_seeds = [int(seed)] if seeds is None else [int(s) for s in seeds]
    for obs, wanted in (("perfect", run_seeds[:1]), ("learned", run_seeds)):
        keys = [(s.name, k) for k in wanted for s in scenarios]
        path = out / "evaluate" / obs / "results.csv"
        if path.is_file() and [(r.scenario, r.seed) for r in read_results(path)] == keys:
            continue
        rows = evaluate_batch(scenarios, make_observer(obs), progress=progress, seeds=wanted)
        write_results_csv(rows, path)


COMPARISON_COLUMNS = (
    "corrector",
    "scenarios",
    "seeds",
    "unsafe_with_h",
    "recovered",
    "recovered_low",
    "recovered_high",
    "regressions",
    "regressions_max",
    "safe_corrected",
    "vs_first",
    "mean_time_increase_pct",
    "w6_time_increase_pct",
    "fallback_rate",
    "monitor_rate",
    "false_alarm_rate",
    "outside_domain_rate",
    "safe_action_rate",
)


def _mean(values: Sequence[float]) -> float:
    vals = [v for v in values if not math.isnan(v)]
    return float(sum(vals) / len(vals)) if vals else math.nan


def corrector_comparison(out: Path, labels: Sequence[str]) -> list[dict[str, Any]]:
    """One row per corrected run ``evaluate/<label>`` against ``evaluate/perfect`` and
    ``evaluate/learned``: recovered, regressions, time increases, fallback/monitor rates.

    Counts are means over the runs' seeds (``recovered_low``/``_high``: the 95 % interval of
    the mean; ``regressions_max``: the most regressions in one seed), time increases the
    mean over seeds; ``vs_first``: McNemar's exact test against the first label on the same
    (scenario, seed) pairs, as ``+a -b p=...`` (a pairs finished safely only by this one, b
    only by the first). ``w6_time_increase_pct`` is the mean over the clear-weather (W6)
    scenarios of the first seed of the corrected time to finish over h*'s (NaN if one of
    them did not finish).
    """
    from percorr.experiment.over_seeds import paired
    from percorr.experiment.tables import compare, summary

    ev = out / "evaluate"
    perfect = read_results(ev / "perfect" / "results.csv")
    learned = read_results(ev / "learned" / "results.csv")
    table = []
    first: list[ScenarioResult] = []
    for label in labels:
        corrected = read_results(ev / label / "results.csv")
        rows = compare(perfect, learned, corrected)
        s = summary(rows)
        over = s["over_seeds"]
        if not first:
            first = corrected
            vs_first = "–"
        else:
            t = paired(corrected, first)
            vs_first = f"+{t['a_only']} -{t['b_only']} p={t['p_value']:.2g}"
        w6_seed = over["seeds"][0]
        rows = [c for c in rows if c.seed == w6_seed]
        w6 = [c.time_increase_pct for c in rows if c.perfect.weather == "W6"]
        extra_path = ev / label / "corrector.csv"
        extra = (
            list(csv.DictReader(extra_path.open(encoding="utf-8"))) if extra_path.is_file() else []
        )

        def col(key: str, _extra: list[dict[str, str]] = extra) -> float:
            vals = [float(r[key]) for r in _extra if r.get(key) not in (None, "", "nan")]
            return _mean(vals)

        table.append(
            {
                "corrector": label,
                "scenarios": s["scenarios"],
                "seeds": len(over["seeds"]),
                "unsafe_with_h": over["unsafe_with_h"]["mean"],
                "recovered": over["recovered"]["mean"],
                "recovered_low": over["recovered"]["low"],
                "recovered_high": over["recovered"]["high"],
                "regressions": over["regressions"]["mean"],
                "regressions_max": over["regressions_max"],
                "safe_corrected": over["safe_corrected"]["mean"],
                "vs_first": vs_first,
                "mean_time_increase_pct": over["mean_time_increase_pct"]["mean"],
                "w6_time_increase_pct": _mean(w6)
                if all(not math.isnan(v) for v in w6)
                else math.nan,
                "fallback_rate": s["mean_fallback_rate_corrected"],
                "monitor_rate": col("monitor_rate"),
                "false_alarm_rate": col("false_alarm_rate"),
                "outside_domain_rate": col("outside_domain_rate"),
                "safe_action_rate": col("safe_action_rate"),
            }
        )
    return table


def write_comparison(table: Sequence[Mapping[str, Any]], stem: Path) -> tuple[Path, Path]:
    """``stem.csv`` and ``stem.md`` of :func:`corrector_comparison`'s rows."""
    from percorr.experiment.tables import markdown

    path_csv = write_csv(table, COMPARISON_COLUMNS, stem.with_suffix(".csv"))

    def fmt(v: Any) -> str:
        if isinstance(v, float):
            return "–" if math.isnan(v) else f"{v:.3g}" if abs(v) < 1 else f"{v:.2f}"
        return str(v)

    body = [[fmt(r[c]) for c in COMPARISON_COLUMNS] for r in table]
    md = stem.with_suffix(".md")
    md.write_text(markdown(list(COMPARISON_COLUMNS), body), encoding="utf-8")
    return md, path_csv
