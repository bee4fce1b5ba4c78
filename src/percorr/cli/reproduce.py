"""``percorr reproduce``: the main job on built-in defaults, everything written into one folder."""

from __future__ import annotations

from pathlib import Path

import typer

from percorr.cli._app import RUN, command, parse_seeds, seeds_option


@command(panel=RUN)
def reproduce(
    out: Path = typer.Option(Path("results"), help="Output folder."),
    seed: int = typer.Option(0, help="Seed (the first of --seeds)."),
    seeds: str = seeds_option("5"),
    learned: bool = typer.Option(True, help="Run the stages with learned perception h."),
    invariant: bool = typer.Option(True, help="Recompute and check the invariant set R."),
    correctors: bool = typer.Option(
        False,
        "--correctors/--no-correctors",
        help="Also run the value, channelwise and robust correctors and the conformance "
        "monitor on the 54 scenarios and compare them (adds 10-20 min).",
    ),
    jobs: int = typer.Option(
        2,
        min=1,
        max=2,
        help="Processes: 2 runs the other stages in a second process beside the 54 scenarios "
        "with h and with h corrected; 1 runs every stage in turn. The results are the same.",
    ),
) -> None:
    """The whole experiment on built-in defaults.

    Writes into one folder: the contact sheet, the 54 scenarios with h*, the invariant set R, the
    accuracy report of h, the 54 scenarios with h, conformance of the shipped contracts in the test
    weathers, the 54 scenarios with h corrected (Tables I-II, summary.json, Figures 3-4, a film),
    environment inference and OUT/report.html. The runs with h and with h corrected use every
    seed of --seeds (5 by default); the headlines are their means, with 95% intervals.
    """
    from percorr.experiment.reproduce import reproduce as run

    run_seeds = parse_seeds(seeds, seed)
    for line in run(
        out,
        seed=run_seeds[0],
        learned=learned,
        invariant=invariant,
        correctors=correctors,
        jobs=jobs,
        seeds=run_seeds,
    ):
        typer.echo(line)
