"""The paper's experiment: the 54 scenarios with h*, with h, and with h corrected by C_J.

:func:`run_observer` evaluates the grid with one observer and saves ``results.csv`` and
``traces.npz``; :func:`write_tables` builds Tables I-II and ``summary.json`` from saved results;
:func:`write_figures` draws the paper's Figures 3 and 4 and the safety grid from saved traces;
:func:`write_html_report` assembles ``report.html``. ``percorr reproduce`` chains them.

Output layout under ``out``::

    evaluate/<observer>/results.csv, traces.npz    perfect, learned, corrected[-<contract>]
    tables/table1.{md,csv}, table2.{md,csv}        the first (main) contract's tables
    tables/table1_<contract>.{md,csv}, ...          the same for every other contract
    summary.json                                    headline numbers, all contracts
    figures/fig3_<scenario>.png, fig4_T1-W6-C3.png, safety_grid.png
    report.html
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from percorr.experiment.corrected import CorrectedObserver
from percorr.experiment.evaluate import (
    ScenarioResult,
    evaluate_batch_log,
    read_results,
    write_results_csv,
)
from percorr.experiment.grid import scenario_grid
from percorr.experiment.observers import DEFAULT_CONTRACT, make_observer
from percorr.experiment.over_seeds import paired
from percorr.experiment.runner import log_scenes
from percorr.experiment.tables import compare, summary, table1, table2, write_table
from percorr.experiment.traces import load_trace, save_trace
from percorr.util.files import write_json

__all__ = [
    "CONFORMANCE_PAIRS",
    "FIG3_SCENARIO",
    "FIG4_SCENARIO",
    "collect_test_weathers",
    "conformance_stage",
    "corrected_label",
    "run_observer",
    "write_figures",
    "write_tables",
]

FIG4_SCENARIO = "T1-W6-C3"  # the paper's Figure 4 scenario
# Figure 3 and the corrected film show one scenario fixed in advance (not picked by its outcome):
# the curved track in the mid-severity weather W3, with the first controller.
FIG3_SCENARIO = "T1-W3-C1"
CONFORMANCE_PAIRS = 1800  # pairs collected in the six test weathers (about 300 each)
CONFORMANCE_SEED = 1  # collection seed of the test-weather pairs (D itself uses seed 0)


def collect_test_weathers(
    out: Path,
    n_pairs: int = CONFORMANCE_PAIRS,
    seed: int = CONFORMANCE_SEED,
    progress: bool = True,
) -> dict[str, Any]:
    """Pairs collected as D is, but in the test weathers W1-W6 (data not in D), by weather,
    with h's confidence columns (``collect --confidence``).

    Also written to ``out/conformance/test_weathers.parquet``. Returns ``{weather: PairDataset}``
    plus ``"W1-W6"``, all of them pooled.
    """
    import numpy as np

    from percorr.experiment.collect import CollectConfig, collect_run, write_collection
    from percorr.experiment.grid import GRID_WEATHERS

    # with h's confidence columns, for contracts that read them (the others read y alone;
    # the columns change no pair); scenes planned as before 2026-12-22, so these pairs, and
    # every contract's numbers on them, are what they were
    run = collect_run(
        n_pairs,
        weathers=GRID_WEATHERS,
        seed=seed,
        progress=progress,
        config=CollectConfig(plan="grid"),
        confidence=True,
    )
    (out / "conformance").mkdir(parents=True, exist_ok=True)
    write_collection(run, out / "conformance" / "test_weathers.parquet")
    ds = run.dataset
    parts: dict[str, Any] = {
        w: ds.subset(np.flatnonzero(run.weather_index == i)) for i, w in enumerate(GRID_WEATHERS)
    }
    parts["W1-W6"] = ds
    return parts


def conformance_stage(
    out: Path, contracts: Sequence[str], datasets: Mapping[str, Any]
) -> dict[str, dict[str, Any]]:
    """Conformance of each contract on the test-weather pairs (per weather, per dimension).

    Writes ``out/conformance/<contract>.{csv,md}`` and returns, per contract, what the summary
    stores under ``"conformance"``: the pooled coverage on W1-W6 with its Clopper-Pearson
    interval, the coverage per weather, and the held-out-D coverage measured when the contract
    was fitted (from its card, for shipped contracts).
    """
    from percorr.contracts import load_contract_card
    from percorr.experiment.conformance_report import conformance_report
    from percorr.experiment.observers import load_contract_spec

    result: dict[str, dict[str, Any]] = {}
    for c in contracts:
        rows = conformance_report(
            load_contract_spec(c),  # type: ignore[arg-type]
            datasets,
            out / "conformance" / Path(c).stem,
            title=f"Conformance of contract {c} on data collected in the test weathers",
        )
        joint = {r.dataset: r for r in rows if r.dimension == "all"}
        pooled = joint["W1-W6"]
        entry: dict[str, Any] = {
            "test_weathers": {
                "coverage": pooled.coverage,
                "ci_low": pooled.ci_low,
                "ci_high": pooled.ci_high,
                "n": pooled.n,
            },
            "per_weather": {k: r.coverage for k, r in joint.items() if k != "W1-W6"},
        }
        if Path(c).suffix != ".pt":
            held = load_contract_card(c)["heldout"]
            entry["held_out_D"] = {
                "coverage": held["coverage"],
                "ci_low": held["ci95"][0],
                "ci_high": held["ci95"][1],
                "n": held["n"],
            }
        result[c] = entry
    return result


def corrected_label(contract: str) -> str:
    """Folder name of a corrected run: ``corrected`` for the default contract (asked for as
    ``default`` or by its own name), ``corrected-<stem>`` for any other."""
    from percorr.contracts.shipped import is_default_contract

    return "corrected" if is_default_contract(contract) else f"corrected-{Path(contract).stem}"


def run_observer(
    observer: str,
    out: Path,
    seed: int = 0,
    contract: str | None = None,
    progress: bool = True,
    film: str | None = None,
    environment: bool = False,
    seeds: Sequence[int] | None = None,
) -> tuple[list[ScenarioResult], Path]:
    """Evaluate the 54 scenarios with ``observer``; write ``results.csv`` and ``traces.npz``.

    ``seeds``: every scenario with each of these seeds, in one batch (``results.csv`` has a row
    per scenario and seed; ``traces.npz`` and the film are the first seed's); by default once
    with ``seed``.

    ``film``: a scenario whose run is also written as a GIF (with the corrected observer's
    lane-frame inset) and a top-down plot under ``out/episode``, from this very batch run, so
    that the film shows the run the tables count. ``environment``: a corrected observer also
    records the inferred weather (shown in the film; the correction is unchanged).
    """
    from percorr.experiment.episode import Recorder, write_episode_files
    from percorr.sim.world import World

    scenarios = scenario_grid()
    label = corrected_label(contract or DEFAULT_CONTRACT) if observer == "corrected" else observer
    obs = make_observer(observer, contract) if observer == "corrected" else make_observer(observer)
    if environment and isinstance(obs, CorrectedObserver):
        from percorr.contracts.environment import load_environment_estimator
        from percorr.runtime.environment import EnvironmentMonitor

        obs.environment = EnvironmentMonitor(load_environment_estimator(), 0.05)
    names = [s.name for s in scenarios]
    run_seeds = [int(seed)] if seeds is None else [int(s) for s in seeds]
    recorder = Recorder(obs, every=6, scale=3, scene=names.index(film)) if film else None
    world = World([sc for _ in run_seeds for sc in scenarios])
    rows, log = evaluate_batch_log(
        scenarios, recorder or obs, progress=progress, world=world, seeds=run_seeds
    )
    folder = out / "evaluate" / label
    path = write_results_csv(rows, folder / "results.csv")
    first = log_scenes(log, slice(0, len(scenarios)))
    save_trace(first, names, folder / "traces.npz")
    if recorder is not None:
        write_episode_files(world, first, recorder, recorder.scene, label, out / "episode")
    return rows, path


def write_tables(
    out: Path,
    contracts: Sequence[str],
    conformance: Mapping[str, Mapping[str, Any]] | None = None,
) -> dict[str, Any]:
    """Tables I-II per contract and ``summary.json`` (the default contract's at the top level).

    ``conformance`` maps a contract to what :func:`summary` stores under ``"conformance"``.
    """
    ev = out / "evaluate"
    perfect = read_results(ev / "perfect" / "results.csv")
    learned = read_results(ev / "learned" / "results.csv")
    by_contract: dict[str, Any] = {}
    for c in contracts:
        rows = compare(perfect, learned, read_results(ev / corrected_label(c) / "results.csv"))
        suffix = "" if c == contracts[0] else f"_{Path(c).stem}"
        write_table(*table1(rows), out / "tables" / f"table1{suffix}")
        write_table(*table2(rows), out / "tables" / f"table2{suffix}")
        by_contract[c] = summary(rows, (conformance or {}).get(c))
    main = dict(by_contract[contracts[0]])
    main["contract"] = contracts[0]
    main["by_contract"] = {c: s for c, s in by_contract.items() if c != contracts[0]}
    # the other contracts against the main one, paired on the same (scenario, seed) runs
    first = read_results(ev / corrected_label(contracts[0]) / "results.csv")
    main["paired"] = {
        c: paired(first, read_results(ev / corrected_label(c) / "results.csv"))
        for c in contracts[1:]
    }
    path = out / "summary.json"
    write_json(path, main, indent=2, sort_keys=True)
    return main


def write_figures(out: Path, contract: str = DEFAULT_CONTRACT) -> Iterator[tuple[Path, str]]:
    """Figures 3 and 4 and the safety grid from saved traces; yields ``(path, caption)``."""
    from percorr.experiment.paper_figures import (
        plot_safety_grid,
        plot_set_over_time,
        plot_steering,
    )

    ev = out / "evaluate"
    label = corrected_label(contract)
    files = [ev / k / "results.csv" for k in ("perfect", "learned", label)]
    rows = compare(*(read_results(f) for f in files))
    grid = plot_safety_grid(rows, out / "figures" / "safety_grid.png")
    yield grid, "Safety of every scenario with h*, with h alone and with h corrected (Table I)."
    name = FIG3_SCENARIO
    corrected = load_trace(ev / label / "traces.npz")
    row = next(c for c in rows if c.name == name)
    status = "finished safely" if row.corrected.finished else row.corrected.violation
    fig3 = plot_set_over_time(
        corrected,
        name,
        out / "figures" / f"fig3_{name}.png",
        title=f"{name}, corrected ({status}): d_F and d_L, truth, h and the predicted set",
    )
    yield (
        fig3,
        (
            f"Figure 3 — {name} with correction: the true value (red), h's observation (green), "
            "the predicted set M^-1(y) (shaded) and the corrector's choice (blue)."
        ),
    )
    perfect = load_trace(ev / "perfect" / "traces.npz")
    fig4 = plot_steering(
        [("h*", perfect), ("h + correction", corrected)],
        FIG4_SCENARIO,
        out / "figures" / f"fig4_{FIG4_SCENARIO}.png",
        title=f"{FIG4_SCENARIO}: steering with h* and with correction",
    )
    yield fig4, f"Figure 4 — steering on {FIG4_SCENARIO} with h* and with h corrected."


def _csv_rows(path: Path) -> list[dict[str, str]]:
    import csv

    with path.open(newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def _read_table(path: Path) -> tuple[list[str], list[list[str]]]:
    import csv

    with path.open(newline="", encoding="utf-8") as fh:
        lines = list(csv.reader(fh))
    return lines[0], lines[1:]


def _width(row: Mapping[str, str]) -> str:
    """Mean set width; for a column whose sets may open to "out of view", the mean over the
    bounded sets and the share opened."""
    share = float(row["open_share"] or 0.0)
    if share <= 0.0:
        return f"{float(row['mean_width']):.3g}"
    bounded = row["mean_width_bounded"]
    text = f"{float(bounded):.3g}" if bounded not in ("", "None") else "–"
    return f"{text} ({100 * share:.0f}% open)"


def _conformance_table(path: Path) -> tuple[list[str], list[list[str]]]:
    """A compact table from a conformance report CSV: one line per data set."""
    rows = _csv_rows(path)
    dims = list(dict.fromkeys(r["dimension"] for r in rows if r["dimension"] != "all"))
    header = ["data", "n", "coverage [95% CI]"] + [f"{d} cov." for d in dims]
    header += [f"{d} width" for d in dims]
    by: dict[str, dict[str, dict[str, str]]] = {}
    for r in rows:
        by.setdefault(r["dataset"], {})[r["dimension"]] = r
    body = []
    for name, rs in by.items():
        a = rs["all"]
        line = [name, a["n"], f"{float(a['coverage']):.3f} [{float(a['ci_low']):.3f}, "]
        line[-1] += f"{float(a['ci_high']):.3f}]"
        line += [f"{float(rs[d]['coverage']):.3f}" for d in dims]
        line += [_width(rs[d]) for d in dims]
        body.append(line)
    return header, body


def _unrecovered_table(s: Mapping[str, Any]) -> tuple[list[str], list[list[str]]]:
    def f(v: Any, digits: int = 2) -> str:
        return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}"

    header = ["scenario", "violation", "at [s]", "true state first outside the set [s]"]
    header += ["lead time [s]", "in-set share of steps"]
    body = [
        [
            u["scenario"],
            u["violation"],
            f(u["violation_time"]),
            f(u["first_set_miss"]),
            f(u["miss_before_violation_s"]),
            f(u["set_coverage"]),
        ]
        for u in s["unrecovered"]
    ]
    return header, body


def _over_seeds_table(summaries: Mapping[str, Any]) -> Any:
    """The headlines over seeds of every contract (``None`` for one seed)."""
    from percorr.experiment.over_seeds import interval_text
    from percorr.experiment.report import ReportTable

    rows = []
    for contract, s in summaries.items():
        over = s.get("over_seeds", {})
        if len(over.get("seeds", [])) < 2:
            continue
        per = over["per_seed"]
        rows.append(
            [
                contract,
                str(len(over["seeds"])),
                interval_text(over["unsafe_with_h"]),
                interval_text(over["recovered"]),
                " ".join(str(int(per[str(k)]["recovered"])) for k in over["seeds"]),
                interval_text(over["regressions"]),
                str(int(over["regressions_max"])),
                interval_text(over["mean_time_increase_pct"], 2),
            ]
        )
    if not rows:
        return None
    header = [
        "contract",
        "seeds",
        "unsafe with h",
        "recovered",
        "recovered per seed",
        "regressions",
        "most regressions in a seed",
        "time increase of the recovered [%]",
    ]
    return ReportTable(
        "Headlines over seeds",
        header,
        rows,
        text="Means over the seeds with 95% Student-t intervals; every scene's random streams "
        "come from the seed and the scene itself. Table I marks the first seed's runs and, "
        "beside each mark, in how many seeds the run finished safely.",
    )


def write_html_report(
    out: Path, contracts: Sequence[str], figures: Sequence[tuple[Path, str]], seed: int = 0
) -> Path:
    """``out/report.html`` from the files the experiment wrote (see :mod:`report`)."""
    from percorr.experiment.report import ReportFigure, ReportTable, render_report

    main = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    summaries = {contracts[0]: main, **main.get("by_contract", {})}
    tables = [
        ReportTable(
            f"Table I — safety per scenario (contract {contracts[0]})",
            *_read_table(out / "tables" / "table1.csv"),
            text="✓: finished safely; ✗: lane departure, collision or timeout. "
            "h: learned perception alone; M^-1: h corrected by (M^-1, C_J, h*).",
        ),
        ReportTable(
            "Table II — increase of the time to finish with correction over h*",
            *_read_table(out / "tables" / "table2.csv"),
            text="✗: the corrected run did not finish safely.",
        ),
    ]
    seeds_table = _over_seeds_table(summaries)
    if seeds_table is not None:
        tables.insert(0, seeds_table)
    if main["unrecovered"]:
        tables.append(
            ReportTable(
                "Scenarios the correction does not recover",
                *_unrecovered_table(main),
                text="When the true state first left the predicted set, and how long before the "
                "violation; the paper attributes its unrecovered scenarios to non-conformance.",
            )
        )
    for c in contracts:
        path = out / "conformance" / f"{Path(c).stem}.csv"
        if path.is_file():
            tables.append(
                ReportTable(
                    f"Conformance of contract {c} on data collected in the test weathers",
                    *_conformance_table(path),
                    text="Share of pairs whose true (theta, d_L, d_F) lies in the predicted set, "
                    "with 95% Clopper-Pearson intervals; mean set width per dimension.",
                )
            )
    correctors = out / "tables" / "correctors.md"
    if correctors.is_file():  # written by `percorr reproduce --correctors`
        lines = [ln for ln in correctors.read_text(encoding="utf-8").splitlines() if "|" in ln]
        cells = [[c.strip() for c in ln.strip().strip("|").split("|")] for ln in lines]
        tables.append(
            ReportTable(
                "Every corrector on the 54 scenarios",
                cells[0],
                cells[2:],
                text="The paper's C_J beside the correctors of percorr.experiment.corrector_runs "
                "(value, channelwise, robust, and behind the conformance monitor).",
            )
        )
    for c in contracts[1:]:
        suffix = f"_{Path(c).stem}"
        path = out / "tables" / f"table1{suffix}.csv"
        if path.is_file():
            tables.append(ReportTable(f"Table I with contract {c}", *_read_table(path)))
    extra = [
        (out / "sheet_learned.png", "What h sees in the six test weathers (Figure 1)."),
        (out / "invariant" / "invariant_set.png", "The invariant set R."),
        (out / "perception" / "accuracy_summary.png", "Accuracy of h per weather."),
    ]
    figs = [ReportFigure(p, c) for p, c in [*figures, *extra]]
    from percorr.experiment.environment_report import environment_report_items
    from percorr.experiment.severity_report import severity_report_items

    for more_tables, more_figures in (
        environment_report_items(out / "environment"),
        severity_report_items(out / "severity"),  # present once `percorr severity-map` has run
    ):
        tables += more_tables
        figs += more_figures
    files = sorted(
        str(p.relative_to(out)) for p in out.rglob("*") if p.is_file() and p.suffix != ".npz"
    )
    return render_report(
        out / "report.html",
        summaries=summaries,
        tables=tables,
        figures=figs,
        files=files,
        seed=seed,
        intro=(
            "The 54 scenarios of the paper's adaptive-cruise-control case study (3 tracks × 6 test "
            "weathers × 3 controllers), each run with the perfect observer h*, with the learned "
            "perception h alone, and with h corrected at runtime by a preimage perception "
            "contract M^-1 and the risk heuristic C_J."
        ),
        world_note=(
            "These are results in percorr's own batched world and renderer, which plays CARLA's "
            "part; they reproduce the method and the shape of the experiment, not CARLA numbers."
        ),
    )
