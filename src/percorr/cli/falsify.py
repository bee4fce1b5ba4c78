"""``percorr falsify``: search a space of scenarios for failures of the closed loop."""

from __future__ import annotations

from pathlib import Path

import typer

from percorr.cli._app import SEARCH, command, fail, parse_names


@command(panel=SEARCH)
def falsify(
    space: Path | None = typer.Option(
        None, help="Search-space TOML file (default: the example shipped with percorr)."
    ),
    out: Path = typer.Option(Path("results/falsify"), help="Output folder (a rerun resumes)."),
    samplers: str = typer.Option(
        "random,ce,sa,mab",
        help="Comma-separated samplers: random (uniform baseline), VerifAI's ce, sa, mab and bo "
        "(Bayesian optimisation: slow, one Gaussian-process fit per candidate).",
    ),
    budget: int = typer.Option(160, help="Simulations per sampler."),
    batch: int = typer.Option(16, help="Candidates per sampler per round (one lockstep batch)."),
    observer: str = typer.Option("corrected", help="perfect, learned or corrected."),
    contract: str = typer.Option(
        "", help="Corrected observer: a contract file (.pt) or a shipped name (default: default)."
    ),
    seed: int = typer.Option(0, help="Seed of the samplers and of the render noise."),
    delta: float = typer.Option(
        0.1, help="RMS distance in the unit cube that makes two failures distinct."
    ),
    backend: str = typer.Option(
        "local", help="local (this process) or ray (RAY_ADDRESS or a local Ray)."
    ),
) -> None:
    """Search for unsafe runs with VerifAI's samplers.

    The samplers are compared with uniform random sampling. Every candidate is scored by its
    robustness (smallest margin to the unsafe set over the run, in metres; <= 0 means unsafe).
    Writes evaluations.parquet/.csv, failures.toml (replay it with the printed percorr evaluate
    command), summary.json, comparison.md and failures_vs_simulations.png. Rerunning the same
    command with the same --out resumes.
    """
    from percorr.search.backends import ObserverSpec, make_backend
    from percorr.search.falsify import FalsifyConfig, load_search_space
    from percorr.search.falsify import falsify as run_falsify
    from percorr.util.progress import Progress

    if contract and observer != "corrected":
        fail("--contract applies only to --observer corrected")
    config = FalsifyConfig(
        samplers=tuple(parse_names(samplers)), budget=budget, batch=batch, seed=seed, delta=delta
    )
    search = load_search_space(space)
    spec = ObserverSpec.create(observer, contract or None)
    rounds = -(-budget // batch) * len(config.samplers)
    runner = make_backend(backend)
    try:
        with Progress(rounds, f"falsify [{observer}] {len(config.samplers)} samplers") as bar:
            result = run_falsify(
                search,
                config,
                spec,
                runner,
                out,
                on_batch=lambda done, total, resumed: bar.update(
                    done, "resumed" if resumed else ""
                ),
            )
    finally:
        runner.close()
    typer.echo((out / "comparison.md").read_text(encoding="utf-8"))
    rep = result.replay
    if rep.get("file"):
        exact = f", {rep['exact']} with the search's robustness" if "exact" in rep else ""
        typer.echo(
            f"{rep['confirmed']} of {rep['found']} failures fail again{exact}; replay them with:"
        )
        typer.echo(f"  {rep['command']}")
    else:
        typer.echo("no failure found")
    typer.echo(f"wrote {out}")
