"""``percorr onpolicy``: contracts refitted on the pairs of the corrected loop that drives."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from percorr.cli._app import DATA, command, fail


@command("onpolicy", panel=DATA)
def onpolicy(
    data: Path = typer.Argument(..., help="Data set D (Parquet, from percorr collect)."),
    out: Path = typer.Option(Path("results/onpolicy"), "--out", help="Output folder."),
    rounds: int = typer.Option(2, help="Refits on the deployed loop's pairs (0: measure only)."),
    corrector: str = typer.Option("value", help="paper, value, channelwise or robust."),
    monitor: bool = typer.Option(False, "--monitor", help="Run the loop behind the monitor."),
    seeds: int = typer.Option(1, help="Seeds per round (every development scene with each)."),
    log_every: int = typer.Option(10, help="Steps between logged pairs (0.05 s each)."),
    method: str = typer.Option("cqr", help="bnn, mc_dropout, ensemble or cqr."),
    preset: str = typer.Option("default", help="The estimator's preset."),
    epochs: int = typer.Option(0, help="Training epochs (0: the preset's)."),
    column_scale: str = typer.Option("per-column", help="shared or per-column inflation."),
) -> None:
    """Refit a contract on the pairs its own loop visits.

    The corrected loop drives the development grid (contract weathers x T1-T3 x C1-C3, never
    W1-W6) with the last round's contract; its coverage is measured on the pairs that loop
    visits, which then join D for the next fit. Writes OUT/round_<r>.pt, OUT/rounds.json and
    OUT/rounds.md (held-out beside closed-loop coverage, and the loop's safety, per round)."""
    from percorr.contracts import load_dataset
    from percorr.errors import ConfigError
    from percorr.experiment.corrector_runs import development_grid
    from percorr.experiment.onpolicy import AccRoundsConfig, rounds_table, run_acc_rounds

    if not data.is_file():
        fail(f"data set not found: {data}")
    if column_scale not in ("shared", "per-column"):
        fail(f"--column-scale must be shared or per-column, got {column_scale!r}")
    try:
        cfg = AccRoundsConfig(
            rounds=rounds,
            corrector=corrector,
            monitor=monitor,
            seeds=seeds,
            log_every=log_every,
            method=method,
            preset=preset,
            epochs=epochs or None,
            column_scale=column_scale.replace("-", "_"),
        )
    except ConfigError as exc:
        fail(str(exc))
    run_acc_rounds(load_dataset(data), development_grid(), cfg, out, log=typer.echo)
    payload = json.loads((out / "rounds.json").read_text(encoding="utf-8"))
    table = rounds_table(payload)
    (out / "rounds.md").write_text(table, encoding="utf-8")
    typer.echo(table)
    typer.echo(f"wrote {out / 'rounds.json'} and {out / 'rounds.md'}")
