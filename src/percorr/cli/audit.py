"""``percorr audit-risk``, ``percorr theorem1-lane`` and ``percorr evaluate-correctors``: does the
corrector's safety argument hold, and how do the correctors compare in the loop."""

from __future__ import annotations

from pathlib import Path

import typer

from percorr.cli._app import GUARANTEES, command, fail, parse_names, parse_seeds, seeds_option


@command("audit-risk", panel=GUARANTEES)
def audit_risk(
    pairs: int = typer.Option(20_000, help="State pairs per kind (global, set, edge)."),
    seed: int = typer.Option(0, help="Seed of the pairs and disturbances."),
    controllers: str = typer.Option("C1,C2,C3", help="Comma-separated controllers."),
    out: Path = typer.Option(Path("results/audit"), help="Output folder (audit.csv, audit.md)."),
) -> None:
    """Audit Definition 2 on R for each corrector.

    Pairs of states, the action for the one the corrector picks, and how often the other state
    leaves R, for the paper's J, value, channelwise and robust.
    """
    from percorr.experiment.corrector_runs import write_csv
    from percorr.runtime.invariant import load_invariant_set
    from percorr.studies.audit import AUDIT_COLUMNS, audit_risk, audit_table

    names = parse_names(controllers)
    bad = [c for c in names if c not in ("C1", "C2", "C3")]
    if bad or not names:
        fail(f"unknown controller(s) {', '.join(bad) or '(none)'}; choose from C1, C2, C3")
    if pairs < 1:
        fail(f"--pairs must be positive, got {pairs}")
    rows = audit_risk(load_invariant_set(), pairs=pairs, seed=seed, controllers=names)
    table = audit_table(rows)
    out.mkdir(parents=True, exist_ok=True)
    (out / "audit.md").write_text(table, encoding="utf-8")
    write_csv([r.as_dict() for r in rows], AUDIT_COLUMNS, out / "audit.csv")
    typer.echo(table)
    typer.echo(f"wrote {out / 'audit.md'} and {out / 'audit.csv'}")


@command("theorem1-lane", panel=GUARANTEES)
def theorem1_lane(
    runs: int = typer.Option(1050, help="Closed-loop runs (adversary kinds cycle over them)."),
    steps: int = typer.Option(300, help="Steps per run (0.1 s each)."),
    seed: int = typer.Option(2024, help="Seed of the initial states, adversaries and samples."),
    out: Path = typer.Option(
        Path("benchmarks/ppc_theorem1_lane"), help="Output stem (.md and .csv are written)."
    ),
) -> None:
    """Check Theorem 1 on lane keeping, per corrector.

    Lane keeping with car following and an exact contract: h alone, the paper's J, value,
    channelwise and robust side by side, under seven adversary families.
    """
    from percorr.studies.theorem1_lane import lane_check, write_lane_check

    if runs < 7 or steps < 1:
        fail("--runs must be >= 7 (one per adversary kind) and --steps >= 1")
    rows = lane_check(runs=runs, steps=steps, seed=seed)
    md, csv_path = write_lane_check(rows, out, runs=runs, steps=steps)
    typer.echo(md.read_text(encoding="utf-8"))
    typer.echo(f"wrote {md} and {csv_path}")


@command("evaluate-correctors", panel=GUARANTEES)
def evaluate_correctors(
    correctors: str = typer.Option(
        "paper,value,channelwise,robust", help="Comma-separated: paper, value, channelwise, robust."
    ),
    monitor: bool = typer.Option(False, help="Also run each one behind the conformance monitor."),
    contract: str = typer.Option("default", help="A contract file (.pt) or a shipped name."),
    grid: str = typer.Option(
        "test", help="test (the 54 scenarios, W1-W6) or development (contract weathers)."
    ),
    out: Path = typer.Option(Path("results"), help="Output folder (evaluate/, tables/)."),
    seed: int = typer.Option(0, help="Seed of the scenes' random streams (render noise)."),
    seeds: str = seeds_option(),
) -> None:
    """Run the grid with each corrector and compare them.

    Runs h* and h too if their results are missing, and writes OUT/evaluate/<label>/ per
    corrector and OUT/tables/correctors.{md,csv}: recovered, regressions, time increases, fallback
    and monitor rates side by side. One corrector alone: percorr evaluate --observer corrected
    --corrector NAME [--monitor].
    """
    from percorr.experiment.corrector_runs import (
        CORRECTORS,
        corrector_comparison,
        corrector_label,
        development_grid,
        ensure_reference_runs,
        run_corrector,
        write_comparison,
    )
    from percorr.experiment.grid import scenario_grid

    chosen = parse_names(correctors)
    bad = [c for c in chosen if c not in CORRECTORS]
    if bad or not chosen:
        fail(f"unknown corrector(s) {', '.join(bad) or '(none)'}; known: {', '.join(CORRECTORS)}")
    if grid not in ("test", "development"):
        fail(f"--grid must be test or development, got {grid!r}")
    scenarios = scenario_grid() if grid == "test" else development_grid()
    run_seeds = parse_seeds(seeds, seed)
    ensure_reference_runs(out, scenarios, seeds=run_seeds)
    labels = []
    for c in chosen:
        for m in (False, True) if monitor else (False,):
            rows, path = run_corrector(
                c, out, contract=contract, monitor=m, scenarios=scenarios, seeds=run_seeds
            )
            labels.append(corrector_label(c, m, contract))
            ok = sum(r.safe and r.finished for r in rows)
            typer.echo(f"{labels[-1]}: {ok}/{len(rows)} safe and finished; wrote {path}")
    table = corrector_comparison(out, labels)
    md, csv_path = write_comparison(table, out / "tables" / "correctors")
    typer.echo(md.read_text(encoding="utf-8"))
    typer.echo(f"wrote {md} and {csv_path}")
