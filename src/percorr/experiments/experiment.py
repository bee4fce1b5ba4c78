"""The paper's experiment: the 54 scenarios with h*, with h, and with h corrected by C_J.

:func:`run_observer` evaluates the grid with one observer and saves ``results.csv`` and
``traces.npz``; :func:`write_tables` builds Tables I-II and ``summary.json`` from saved results;
:func:`write_figures` draws the paper's Figures 3 and 4 and the safety grid from saved traces;
:func:`write_html_report` assembles ``report.html``. ``percorr reproduce`` chains them.

Output layout under ``out``::

    evaluate/<observer>/results.csv, traces.npz    perfect, learned, corrected[-<contract>]
    tables/table1.{md,csv}, table2.{md,csv}        the default contract's tables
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

from percorr.experiments.evaluate import (
    ScenarioResult,
    evaluate_batch_log,
    read_results,
    write_results_csv,
)
from percorr.experiments.grid import scenario_grid
from percorr.experiments.observers import DEFAULT_CONTRACT, make_observer
from percorr.experiments.tables import compare, summary, table1, table2, write_table
from percorr.experiments.traces import load_trace, save_trace

__all__ = [
    "FIG4_SCENARIO",
    "corrected_label",
    "pick_figure3_scenario",
    "run_observer",
    "write_figures",
    "write_tables",
]

FIG4_SCENARIO = "T1-W6-C3"  # the paper's Figure 4 scenario


def corrected_label(contract: str) -> str:
    """Folder name of a corrected run: ``corrected`` for the default contract."""
    return "corrected" if contract == DEFAULT_CONTRACT else f"corrected-{Path(contract).stem}"


def run_observer(
    observer: str, out: Path, seed: int = 0, contract: str | None = None, progress: bool = True
) -> tuple[list[ScenarioResult], Path]:
    """Evaluate the 54 scenarios with ``observer``; write ``results.csv`` and ``traces.npz``."""
    scenarios = scenario_grid()
    label = corrected_label(contract or DEFAULT_CONTRACT) if observer == "corrected" else observer
    obs = make_observer(observer, contract) if observer == "corrected" else make_observer(observer)
    rows, log = evaluate_batch_log(scenarios, obs, seed=seed, progress=progress)
    folder = out / "evaluate" / label
    path = write_results_csv(rows, folder / "results.csv")
    save_trace(log, [s.name for s in scenarios], folder / "traces.npz")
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
        suffix = "" if c == DEFAULT_CONTRACT else f"_{Path(c).stem}"
        write_table(*table1(rows), out / "tables" / f"table1{suffix}")
        write_table(*table2(rows), out / "tables" / f"table2{suffix}")
        by_contract[c] = summary(rows, (conformance or {}).get(c))
    main = dict(by_contract[contracts[0]])
    main["contract"] = contracts[0]
    main["by_contract"] = {c: s for c, s in by_contract.items() if c != contracts[0]}
    path = out / "summary.json"
    path.write_text(json.dumps(_jsonable(main), indent=2, sort_keys=True) + "\n", encoding="utf-8")
    return main


def _jsonable(obj: Any) -> Any:
    """NaN -> None, recursively, so that ``summary.json`` is strict JSON."""
    if isinstance(obj, float) and math.isnan(obj):
        return None
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    return obj


def pick_figure3_scenario(perfect: Path, learned: Path, corrected: Path) -> str:
    """The scenario Figure 3 shows: the first one (in grid order, test weathers W1-W5 first)
    that h alone fails and correction recovers; else the first that h fails."""
    rows = compare(read_results(perfect), read_results(learned), read_results(corrected))
    unsafe = [c for c in rows if not (c.learned.safe and c.learned.finished)]
    recovered = [c for c in unsafe if c.corrected.safe and c.corrected.finished]
    pool = recovered or unsafe or rows
    order = sorted(pool, key=lambda c: (c.perfect.weather, c.perfect.track, c.perfect.controller))
    return order[0].name


def write_figures(out: Path, contract: str = DEFAULT_CONTRACT) -> Iterator[tuple[Path, str]]:
    """Figures 3 and 4 and the safety grid from saved traces; yields ``(path, caption)``."""
    from percorr.experiments.paper_figures import (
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
    name = pick_figure3_scenario(*files)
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
            "the predicted set M^-1(y) (shaded) and the corrector's choice (blue line)."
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
