"""``percorr reproduce``: the main job on built-in defaults, everything written into one folder."""

from __future__ import annotations

from pathlib import Path

import typer

from percorr.cli._app import app


@app.command()
def reproduce(
    out: Path = typer.Option(Path("results"), help="Output folder."),
    seed: int = typer.Option(0, help="Seed."),
    learned: bool = typer.Option(True, help="Also run the 54 scenarios with learned perception h."),
) -> None:
    """Contact sheet, demo episode, and the 54-scenario evaluation (h*, then h)."""
    from percorr.experiments.reproduce import reproduce as run

    for line in run(out, seed=seed, learned=learned):
        typer.echo(line)
