"""``percorr fit-ppc``, ``percorr conformance`` and ``percorr compare-ppc``."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from percorr.cli._app import app, fail, parse_names


@app.command("fit-ppc")
def fit_ppc(
    data: Path = typer.Argument(..., help="Data set D (Parquet, percorr.dataset schema)."),
    out: Path = typer.Option(..., "--out", help="Contract file to write."),
    method: str = typer.Option("bnn", help="bnn, mc_dropout, ensemble or cqr."),
    preset: str = typer.Option("default", help="paper, default or fast (bnn: paper or fast)."),
    state: str = typer.Option(
        "", help="Comma-separated state columns the contract covers (default: all x columns)."
    ),
    cal_fraction: float = typer.Option(
        0.2, help="Fraction held out for conformal calibration (0 = no calibration)."
    ),
    confidence_level: float = typer.Option(0.9, help="Target coverage of the calibrated set."),
    epochs: int = typer.Option(0, help="Override the preset's number of epochs (0 = keep)."),
    seed: int = typer.Option(0, help="Seed for the split, the weights and the sample banks."),
) -> None:
    """Fit a preimage perception contract on D, calibrate it, and save it."""
    from percorr.contracts import load_dataset, make_estimator, save_contract
    from percorr.rng import make_rng

    if not 0.0 <= cal_fraction < 1.0:
        fail(f"--cal-fraction must be in [0, 1), got {cal_fraction}")
    ds = load_dataset(data)
    cols = parse_names(state)
    if cols:
        ds = ds.select_state(cols)
    overrides = {"epochs": epochs} if epochs > 0 else {}
    est = make_estimator(method, preset, **overrides)
    rng = make_rng(seed)
    if cal_fraction > 0:
        train, cal = ds.split((1.0 - cal_fraction, cal_fraction), rng)
    else:
        train, cal = ds, None
    typer.echo(
        f"fitting {method} ({preset}) on {len(train)} pairs: y={list(ds.y_names)} -> "
        f"x={list(ds.x_names)}" + (f" (+ e={list(ds.e_names)})" if ds.e_names else ""),
        err=True,
    )
    est.fit(
        train.Y,
        train.X,
        train.E,
        rng=rng,
        y_names=ds.y_names,
        x_names=ds.x_names,
        e_names=ds.e_names,
    )
    msg = f"trained in {est.fit_seconds:.1f} s"
    if cal is not None:
        est.conformalize(cal.Y, cal.X, confidence_level=confidence_level)
        msg += f"; calibrated on {len(cal)} pairs, q = {est.quantile:.4g} std"
    save_contract(est, out)
    typer.echo(f"{msg}; wrote {out}")


@app.command("conformance")
def conformance_cmd(
    contract: Path = typer.Argument(..., help="Contract file from fit-ppc."),
    data: Path = typer.Argument(..., help="Held-out data set (Parquet)."),
    raw: bool = typer.Option(False, "--raw", help="Use the uncalibrated hull."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
) -> None:
    """Coverage of the true state by the contract's sets (Clopper-Pearson 95%) and set size."""
    from percorr.contracts import conformance, load_contract, load_dataset

    est = load_contract(contract)
    ds = load_dataset(data)
    if tuple(ds.y_names) != est.y_names:
        fail(
            f"data set y columns {list(ds.y_names)} differ from the contract's {list(est.y_names)}"
        )
    ds = ds.select_state(est.x_names)
    calibrated = not raw
    if calibrated and est.quantile is None:
        fail("the contract is not calibrated; pass --raw or refit with --cal-fraction > 0")
    rep = conformance(est.predict_set(ds.Y, calibrated=calibrated), ds.X)
    if as_json:
        typer.echo(
            json.dumps(
                {
                    "n": rep.n,
                    "k": rep.k,
                    "coverage": rep.coverage,
                    "ci_low": rep.ci_low,
                    "ci_high": rep.ci_high,
                    "mean_set_size_std": rep.mean_size,
                    "per_dim_coverage": dict(zip(rep.names, rep.per_dim.tolist(), strict=True)),
                    "mean_width": dict(zip(rep.names, rep.mean_width.tolist(), strict=True)),
                    "calibrated": calibrated,
                    "confidence_level": est.confidence_level,
                },
                sort_keys=True,
            )
        )
        return
    kind = f"calibrated to {est.confidence_level}" if calibrated else "raw hull"
    typer.echo(f"{est.kind} contract ({kind}) on {rep.n} pairs: {rep.summary()}")
    for name, cov, w in zip(rep.names, rep.per_dim, rep.mean_width, strict=True):
        typer.echo(f"  {name:12s} coverage {cov:.3f}  mean width {w:.4g}")


@app.command("compare-ppc")
def compare_ppc(
    out_dir: Path = typer.Option(Path("benchmarks"), help="Where to write the tables."),
    n: int = typer.Option(5000, help="Synthetic pairs."),
    seed: int = typer.Option(0),
    confidence_level: float = typer.Option(0.9),
    quick: bool = typer.Option(False, help="Tiny budgets (a smoke test, not results)."),
    torchbnn: bool = typer.Option(True, help="Train the torchbnn peer side by side."),
    save_contracts: Path | None = typer.Option(
        None, help="Also save every fitted contract into this folder."
    ),
) -> None:
    """Compare every estimator, calibrated and not, and check Theorem 1 (CSV + Markdown)."""
    from percorr.experiments.ppc_compare import run_comparison

    if n < 100:
        fail(f"--n must be at least 100, got {n}")
    run_comparison(
        out_dir,
        n=n,
        seed=seed,
        confidence_level=confidence_level,
        quick=quick,
        torchbnn=torchbnn,
        contracts_dir=save_contracts,
        log=lambda m: typer.echo(m, err=True),
    )
    for stem in ("ppc_comparison", "ppc_torchbnn", "ppc_theorem1"):
        md = out_dir / f"{stem}.md"
        if md.exists():
            typer.echo(md.read_text(encoding="utf-8"))
