"""``percorr reproduce``: the main job on built-in defaults, everything written into one folder."""

from __future__ import annotations

from pathlib import Path

import typer

from percorr.cli._app import app


@app.command()
def reproduce(
    out: Path = typer.Option(Path("results"), help="Output folder."),
    seed: int = typer.Option(0, help="Seed."),
    learned: bool = typer.Option(True, help="Run the stages with learned perception h."),
    invariant: bool = typer.Option(True, help="Recompute and check the invariant set R."),
) -> None:
    """Everything on built-in defaults: contact sheet, demo episodes, the 54 scenarios with h*,
    the invariant set R, the accuracy report of h, and the 54 scenarios with h."""
    from percorr.experiments.reproduce import reproduce as run

    for line in run(out, seed=seed, learned=learned, invariant=invariant):
        typer.echo(line)
