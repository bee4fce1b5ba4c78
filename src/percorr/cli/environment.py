"""``percorr fit-env`` and ``percorr env-report``: environment inference from h's observations."""

from __future__ import annotations

from pathlib import Path

import typer

from percorr.cli._app import DATA, command, fail, parse_names

_SHIPPED_COMMAND = "percorr fit-env D.parquet --out src/percorr/data/environment/environment.json"


@command("fit-env", panel=DATA)
def fit_env(
    data: Path = typer.Argument(..., help="Data set D (a percorr collect file: episode, time)."),
    out: Path = typer.Option(..., "--out", help="Estimator file to write (JSON)."),
    window: int = typer.Option(20, help="Observations per window."),
    ridge: float = typer.Option(100.0, help="L2 penalty of the ridge regression."),
    confidence_level: float = typer.Option(0.9, help="Coverage of the joint interval box."),
    holdout: float = typer.Option(0.2, help="Share of each weather's episodes held out."),
    seed: int = typer.Option(0, help="Seed of the held-out episode draw."),
) -> None:
    """Fit the environment estimator on D.

    It infers the weather (fog, rain and sun altitude) from 6 s windows of h's outputs y. The
    shipped estimator is rebuilt with the defaults: percorr fit-env D.parquet --out
    src/percorr/data/environment/environment.json
    """
    from percorr.contracts import load_dataset
    from percorr.contracts.environment import (
        ENV_FIELDS,
        EnvironmentConfig,
        file_sha256,
        fit_on_dataset,
        read_episode_columns,
    )

    if not data.is_file():
        fail(f"data set file not found: {data}")
    ds = load_dataset(data)
    episode, time = read_episode_columns(data)
    config = EnvironmentConfig(window=window, ridge=ridge, confidence_level=confidence_level)
    est, train, test = fit_on_dataset(ds, episode, time, config=config, holdout=holdout, seed=seed)
    est.info.update(
        {
            "data": data.name,
            "data_sha256": file_sha256(data),
            "pairs": len(ds),
            "weathers": ds.info.get("weathers", []),
            "command": _SHIPPED_COMMAND
            if (window, ridge, confidence_level, holdout, seed) == (20, 100.0, 0.9, 0.2, 0)
            else "",
        }
    )
    path = est.save(out)
    cv = est.cv
    typer.echo(
        f"{len(train)} training windows from {cv['environments']} weathers, "
        f"{len(test)} held-out windows"
    )
    typer.echo(
        "leave-one-weather-out MAE: "
        + ", ".join(
            f"{f} {cv['mae'][f]:.1f} (constant {cv['mae_constant'][f]:.1f})" for f in ENV_FIELDS
        )
    )
    typer.echo(
        f"box coverage {cv['box_coverage']:.3f} at {confidence_level}; widths "
        + ", ".join(f"{f} {cv['width'][f]:.1f}" for f in ENV_FIELDS)
    )
    typer.echo(f"wrote {path}")


@command("env-report", panel=DATA)
def env_report(
    out: Path = typer.Option(Path("results/environment"), help="Output folder."),
    data: Path | None = typer.Option(
        None, help="D, for the rows of its held-out episodes (default: no such rows)."
    ),
    estimator: Path | None = typer.Option(
        None, help="Estimator file (default: the shipped one, fitted on D)."
    ),
    traces: str = typer.Option(
        "", help="Comma-separated grid traces.npz files for the closed-loop rows."
    ),
    weathers: str = typer.Option(
        "W1,W2,W3,W4,W5,W6", help="Test weathers to collect pairs in ('' = none)."
    ),
    contracts: str = typer.Option(
        "", help="Comma-separated BNN contracts (files or shipped names) whose e-head to report."
    ),
    pairs: int = typer.Option(1000, help="Pairs collected per test weather."),
    progress: bool = typer.Option(True, help="Show progress on stderr."),
) -> None:
    """Accuracy of the inferred environment per test weather.

    With the rates at which it is flagged outside the contract's E'. Writes environment.csv
    (one row per data source x method x weather) and environment.png.
    """
    from percorr.contracts.environment import load_environment_estimator
    from percorr.experiment.environment_report import write_environment_report
    from percorr.experiment.observers import load_contract_spec

    if pairs <= 0:
        fail(f"--pairs must be positive, got {pairs}")
    trace_paths = [Path(t) for t in parse_names(traces)]
    for t in trace_paths:
        if not t.is_file():
            fail(f"trace file not found: {t}")
    est = load_environment_estimator(estimator)
    heads = {Path(c).stem: load_contract_spec(c) for c in parse_names(contracts)}
    rows, csv_path, fig = write_environment_report(
        out,
        data=data,
        estimator=est,
        traces=trace_paths,
        test_weathers=parse_names(weathers),
        contracts=heads,
        pairs=pairs,
        progress=progress,
    )
    typer.echo(
        f"{'data':12s} {'method':18s} {'weather':10s} {'windows':>7s}  MAE fog  rain   alt"
        "  cover  flag  est-out true-out"
    )
    for r in rows:
        typer.echo(
            f"{r.source:12s} {r.method:18s} {r.weather:10s} {r.windows:7d}  "
            f"{r.mae[0]:6.1f} {r.mae[1]:5.1f} {r.mae[2]:5.1f}  {r.box_coverage:5.3f} "
            f"{r.outside_rate:5.3f}  {r.point_outside_rate:5.3f}   {r.true_outside:4.2f}"
        )
    typer.echo(f"wrote {csv_path} and {fig}")
