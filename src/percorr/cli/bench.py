"""``percorr bench``: the performance figures that the README and the issues quote."""

from __future__ import annotations

import json

import typer

from percorr.cli._app import UTILITIES, command, fail, parse_names


@command(panel=UTILITIES)
def bench(
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object and nothing else."),
    only: str = typer.Option("", help="Comma-separated benchmark groups to run (default: all)."),
    quick: bool = typer.Option(False, help="Fewer repetitions (for smoke tests)."),
) -> None:
    """Measure the throughput and latency of every stage.

    The world, the renderer, perception and the corrector. Prints one line per figure (or one JSON
    object with --json) with the machine's details.
    """
    from percorr import bench as bench_mod

    groups = parse_names(only) or list(bench_mod.GROUPS)
    unknown = [g for g in groups if g not in bench_mod.GROUPS]
    if unknown:
        fail(
            f"unknown benchmark group(s) {', '.join(unknown)}; known: {', '.join(bench_mod.GROUPS)}"
        )
    result: dict[str, object] = {"machine": bench_mod.machine_info()}
    for g in groups:
        if not as_json:
            typer.echo(f"running {g} ...", err=True)
        result.update(bench_mod.GROUPS[g](quick))
    if as_json:
        typer.echo(json.dumps(result, sort_keys=True))
    else:
        for k, v in result.items():
            typer.echo(f"{k:45s} {v}")
