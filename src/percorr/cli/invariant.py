"""``percorr invariant-set``: compute, check, save and draw the invariant set R."""

from __future__ import annotations

from pathlib import Path

import typer

from percorr.cli._app import GUARANTEES, command, fail


@command("invariant-set", panel=GUARANTEES)
def invariant_set(
    out: Path = typer.Option(Path("results/invariant"), help="Output folder."),
    samples: int = typer.Option(
        20_000, help="Fresh states sampled in R for the one-step check (at least 10000)."
    ),
    runs: int = typer.Option(300, help="Closed-loop runs started in R (10 s each)."),
    seed: int = typer.Option(0, help="Seed of the checks (the computation draws no randoms)."),
    quick: bool = typer.Option(False, help="Coarse grids (seconds): for smoke tests only."),
) -> None:
    """Compute, check, save and draw the invariant set R.

    R is the invariant set of the ACC loop under h* and C1-C3. Writes OUT/invariant_set.npz,
    OUT/invariant_check.json, OUT/invariant_traces.npz and OUT/invariant_set.png, and prints the
    share of next states inside R per controller.
    """
    from percorr.experiment.invariant_set import InvariantConfig, build_invariant_set

    if samples < 10_000 and not quick:
        fail(f"--samples must be at least 10000 (got {samples}); --quick allows fewer")
    if samples < 1 or runs < 1:
        fail("--samples and --runs must be positive")
    last: dict[str, int] = {}

    def progress(stage: str, done: int, total: int) -> None:
        step = max(1, total // 10)
        if done == total or done - last.get(stage, 0) >= step:
            last[stage] = done
            typer.echo(f"  {stage}: {done}/{total}", err=True)

    config = InvariantConfig.quick() if quick else InvariantConfig()
    typer.echo(f"computing R into {out} ...", err=True)
    checks = build_invariant_set(
        out, config, samples=samples, runs=runs, seed=seed, progress=progress
    )
    typer.echo(f"wrote {out / 'invariant_set.npz'} and {out / 'invariant_set.png'}")
    typer.echo("one-step invariance (next state in R, fresh samples uniform in R):")
    for c, r in checks["one_step"].items():
        lo, hi = r["share_ci"]
        typer.echo(
            f"  {c}: {r['inside']}/{r['samples']} = {100 * r['share']:.3f}% "
            f"(95% CI {100 * lo:.3f}-{100 * hi:.3f}%), "
            f"within {r['slack']} m: {100 * r['share_slack']:.3f}%"
        )
    typer.echo("stress tests on the edge of R (extreme: lead braking 8 m/s^2, integral +I_max):")
    for key in ("edge_lateral", "edge_lateral_extreme", "edge_gap", "edge_gap_extreme"):
        shares = ", ".join(
            f"{c} {100 * r['share']:.2f}% ({100 * r['share_slack']:.2f}% within {r['slack']} m)"
            for c, r in checks[key].items()
        )
        typer.echo(f"  {key.replace('_', ' ')}: {shares}")
    loop = ", ".join(
        f"{c} {v['runs_never_left']}/{v['runs']}" for c, v in checks["closed_loop"].items()
    )
    typer.echo(f"closed-loop runs from R that never left it: {loop}")
    grid = ", ".join(f"{c} {v['inside']}/{v['states']}" for c, v in checks["grid"].items())
    typer.echo(f"54 grid scenarios under h*, visited states in R: {grid}")
