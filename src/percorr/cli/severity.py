"""``percorr severity-map``: safety of h and of the corrected loop over fog x precipitation."""

from __future__ import annotations

from pathlib import Path

import typer

from percorr.cli._app import SEARCH, command, fail, parse_names, parse_seeds, seeds_option


@command("severity-map", panel=SEARCH)
def severity_map(
    out: Path = typer.Option(Path("results/severity"), help="Output folder."),
    grid: int = typer.Option(8, help="Levels per axis (fog and rain, evenly 0..100 %)."),
    contract: str = typer.Option(
        "default", help="Contract of the corrected loop: a file (.pt) or a shipped name."
    ),
    base: str = typer.Option("day", help="Base weather for the other fields: day, dusk or night."),
    tracks: str = typer.Option("T1,T2,T3", help="Comma-separated tracks."),
    controllers: str = typer.Option("C1,C2,C3", help="Comma-separated controllers."),
    batch_size: int = typer.Option(72, help="Scenarios per lockstep batch."),
    timeout: float = typer.Option(90.0, help="Time limit of every run [s]."),
    seed: int = typer.Option(0, help="Seed of the scenes' random streams (render noise)."),
    seeds: str = seeds_option(),
    backend: str = typer.Option(
        "local", help="local (this process) or ray (Ray tasks; RAY_ADDRESS or a local Ray)."
    ),
    progress: bool = typer.Option(True, help="Show progress on stderr."),
) -> None:
    """Map the safety of h and h corrected over fog x rain.

    Runs every fog x rain cell x track x controller; writes severity.csv, severity_map.png and
    timing.json. Resumable: batches already in OUT/batches are skipped.
    """
    from percorr.experiment.observers import load_contract_spec
    from percorr.experiment.severity_report import read_severity_csv, severity_summary
    from percorr.search.backends import BACKENDS
    from percorr.search.severity import SeverityConfig, run_severity_map

    config = SeverityConfig(
        grid=grid,
        tracks=tuple(parse_names(tracks)),
        controllers=tuple(parse_names(controllers)),
        base=base,
        batch_size=batch_size,
        seed=seed,
        contract=contract,
        timeout=timeout,
        seeds=tuple(parse_seeds(seeds, seed)),
    )
    if backend not in BACKENDS:
        fail(f"unknown backend {backend!r}; known: {', '.join(BACKENDS)}")
    load_contract_spec(contract)  # a bad contract fails now, not after the h sweep
    csv_path, fig, timing = run_severity_map(out, config, progress=progress, backend=backend)
    s = severity_summary(read_severity_csv(csv_path))
    typer.echo(
        f"{s['runs']} runs in {s['cells']} cells: not finished safely with h {s['h_fail']}, "
        f"corrected {s['corrected_fail']}; recovered {s['recovered']}, "
        f"regressions {s['regressions']}"
    )
    typer.echo("cells: " + ", ".join(f"{k} {v}" for k, v in s["cells_by_class"].items()))
    typer.echo(
        f"{timing['batches_run']}/{timing['batches']} batches run in {timing['wall_seconds']} s "
        f"(h {timing['learned_scene_steps_per_s']} scene-steps/s, corrected "
        f"{timing['corrected_scene_steps_per_s']}); load average "
        f"{timing['load_average_start'][0]} -> {timing['load_average_end'][0]}"
    )
    typer.echo(f"wrote {csv_path}, {fig} and {out / 'timing.json'}")
