"""``percorr evaluate``: run the 54-scenario grid (or a subset, or custom scenarios)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import typer

from percorr.cli._app import (
    RUN,
    check_corrected_options,
    command,
    contract_option,
    corrector_option,
    fail,
    monitor_option,
    parse_names,
    parse_seeds,
    seeds_option,
)

if TYPE_CHECKING:
    from percorr.experiment.evaluate import ScenarioResult
    from percorr.search.backends import BatchResult, ObserverSpec
    from percorr.sim.scenario import Scenario

_DEFAULT_OUT = Path("results/evaluate")


@command(panel=RUN)
def evaluate(
    observer: str = typer.Option(
        "perfect",
        help="perfect (h*), learned (h), filtered (h + lane filter) or corrected "
        "(h + M^-1, a corrector, h*).",
    ),
    contract: str = contract_option(),
    corrector: str = corrector_option(),
    monitor: bool = monitor_option(),
    out: Path | None = typer.Option(
        None,
        show_default=False,
        help="Output folder for results.csv (default: results/evaluate; with another "
        "--corrector or --monitor: results/evaluate/<label>, e.g. corrected-value-monitor).",
    ),
    scenarios: str = typer.Option(
        "", help="Comma-separated grid names like T1-W3-C2 (default: all 54)."
    ),
    scenario_file: Path | None = typer.Option(
        None, help="TOML file of custom scenarios (one [[scenario]] table each)."
    ),
    seed: int = typer.Option(0, help="Seed of the scenes' random streams (render noise)."),
    seeds: str = seeds_option(),
    backend: str = typer.Option(
        "local", help="local (this process) or ray (Ray tasks; RAY_ADDRESS or a local Ray)."
    ),
    batch_size: int = typer.Option(
        0,
        help="Scenarios per lockstep batch (0: all in one). With batches or --backend ray the "
        "run is a sweep: finished batches are kept in OUT/batches and a rerun resumes.",
    ),
) -> None:
    """Run scenarios with one observer; write results.csv.

    Runs the scenarios as lockstep batches and prints the safety table. With --observer
    corrected every step runs h on the camera image, predicts the set M^-1(y)
    with the contract and corrects: the default (--corrector paper) picks the riskiest candidate
    inside R (C_J with the paper's J) and feeds h* of it to the controller; --corrector value,
    channelwise or robust and --monitor run the loops of evaluate-correctors. results.csv then
    also reports fallback rate, set widths, how much the correction changed y, and the set's
    coverage of the true state.
    """
    from percorr.experiment.evaluate import evaluate_batch, safety_table, write_results_csv
    from percorr.experiment.grid import scenario_grid, select_scenarios
    from percorr.experiment.observers import make_loop
    from percorr.sim.scenario import load_scenarios_toml

    if scenarios and scenario_file is not None:
        fail("give either --scenarios or --scenario-file, not both")
    check_corrected_options(observer, contract, corrector, monitor)
    if batch_size < 0:
        fail(f"--batch-size must be >= 0, got {batch_size}")
    if scenario_file is not None:
        chosen = load_scenarios_toml(scenario_file)
    elif scenarios:
        chosen = select_scenarios(parse_names(scenarios))
    else:
        chosen = scenario_grid()
    label = observer  # the default path: results/evaluate/results.csv, as always
    if corrector != "paper" or monitor:
        from percorr.experiment.corrector_runs import corrector_label

        label = corrector_label(corrector, monitor, contract or "default")
        out = out if out is not None else _DEFAULT_OUT / label
    out = out if out is not None else _DEFAULT_OUT
    run_seeds = parse_seeds(seeds, seed)
    if backend == "local" and batch_size == 0:
        loop = make_loop(observer, contract or None, corrector, monitor)
        rows = evaluate_batch(
            chosen, loop.observer, make_controller=loop.make_controller, seeds=run_seeds
        )
    else:
        from percorr.search.backends import ObserverSpec

        spec = ObserverSpec.create(observer, contract or None, corrector, monitor)
        rows = [
            r for s in run_seeds for r in _sweep(chosen, spec, label, s, backend, batch_size, out)
        ]
    path = write_results_csv(rows, out / "results.csv")
    typer.echo(safety_table(rows))
    typer.echo(f"wrote {path}")


def _sweep(
    chosen: Sequence[Scenario],
    spec: ObserverSpec,
    label: str,
    seed: int,
    backend: str,
    size: int,
    out: Path,
) -> list[ScenarioResult]:
    """The scenarios as a resumable sweep of batches on a backend (same rows, same order)."""
    from percorr.search.backends import make_backend, run_sweep, split_batches, sweep_rows
    from percorr.util.progress import Progress

    jobs = split_batches(chosen, size)
    runner = make_backend(backend)
    try:
        with Progress(len(jobs), f"evaluate [{label}] {len(jobs)} batches on {backend}") as bar:
            count = [0]

            def step(result: BatchResult, resumed: bool) -> None:
                count[0] += 1
                bar.update(count[0], "resumed" if resumed else "")

            results = run_sweep(jobs, spec, seed, runner, out / "batches", on_result=step)
    finally:
        runner.close()
    return sweep_rows(results)
