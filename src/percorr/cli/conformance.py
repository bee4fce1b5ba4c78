"""``percorr conformance``, ``percorr conformance-report`` and ``percorr compare-ppc``: measure
perception contracts on held-out pairs, and compare estimators."""

from __future__ import annotations

import json
from pathlib import Path
from typing import cast

import typer

from percorr.cli._app import DATA, command, fail
from percorr.util.files import file_sha256


@command("conformance", panel=DATA)
def conformance_cmd(
    contract: str = typer.Argument(
        ..., help="Contract file from fit-ppc, or a shipped name (default, bnn, paper_bnn)."
    ),
    data: Path = typer.Argument(..., help="Held-out data set (Parquet)."),
    raw: bool = typer.Option(False, "--raw", help="Use the uncalibrated hull."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
) -> None:
    """Coverage and size of a contract's sets on a data set.

    Coverage with its Clopper-Pearson 95% interval (and, for a data set with an episode column,
    a cluster-bootstrap interval over its episodes), overall and per state column, and the mean
    set widths: for a column whose sets open to the 'no lead' sentinel (the gap), over the sets
    not opened, with the share opened.
    """
    from percorr.contracts import PPCEstimator, cluster_bootstrap, conformance, load_dataset
    from percorr.experiment.observers import load_contract_spec

    est = cast(PPCEstimator, load_contract_spec(contract))
    ds = load_dataset(data)
    ds = ds.contract_view(est.y_names).select_state(est.x_names)
    calibrated = not raw
    if calibrated and est.quantile is None:
        fail("the contract is not calibrated; pass --raw or refit with --cal-fraction > 0")
    pset = est.predict_set(ds.Y, calibrated=calibrated)
    rep = conformance(pset, ds.X, transform=est.transform)
    cluster = None
    if ds.groups is not None and ds.n_groups >= 2:
        cluster = cluster_bootstrap(pset.contains(ds.X), ds.groups)

    def num(v: float) -> float | None:
        return float(v) if v == v else None  # NaN (every set open) -> null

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
                    "mean_width_bounded": {
                        n: num(v) for n, v in zip(rep.names, rep.mean_width_bounded, strict=True)
                    },
                    "open_share": dict(zip(rep.names, rep.open_share.tolist(), strict=True)),
                    "episodes": None if cluster is None else ds.n_groups,
                    "ci95_cluster_bootstrap": None if cluster is None else list(cluster),
                    "calibrated": calibrated,
                    "confidence_level": est.confidence_level,
                },
                sort_keys=True,
            )
        )
        return
    kind = f"calibrated to {est.confidence_level}" if calibrated else "raw hull"
    typer.echo(f"{est.kind} contract ({kind}) on {rep.n} pairs: {rep.summary()}")
    if cluster is not None:
        typer.echo(
            f"  over its {ds.n_groups} episodes (cluster bootstrap, 95 %): "
            f"[{cluster[0]:.3f}, {cluster[1]:.3f}]"
        )
    for j, name in enumerate(rep.names):
        opened = float(rep.open_share[j])
        if opened > 0.0:
            wb = rep.mean_width_bounded[j]
            width = (
                f"mean width {wb:.4g} over the sets not opened ({100 * opened:.0f} % opened to "
                "'possibly out of view')"
                if wb == wb
                else "every set opened to 'possibly out of view'"
            )
        else:
            width = f"mean width {rep.mean_width[j]:.4g}"
        typer.echo(f"  {name:12s} coverage {rep.per_dim[j]:.3f}  {width}")


def _dataset_label(path: Path) -> str:
    """``test_W3.parquet`` -> ``W3``; other files by their stem."""
    stem = path.stem
    return stem[5:] if stem.startswith("test_") and len(stem) > 5 else stem


@command("conformance-report", panel=DATA)
def conformance_report_cmd(
    files: list[Path] = typer.Argument(None, help="Data sets (Parquet), e.g. test_W*.parquet."),
    data: list[Path] = typer.Option(
        [], "--data", help="A data set (repeatable; same as the positional arguments)."
    ),
    contract: str = typer.Option(
        "default", help="A shipped contract (default, bnn, paper_bnn) or a contract file."
    ),
    heldout: Path | None = typer.Option(
        None,
        help="D itself: add its held-out test part (the split and seed of the contract's card; "
        "D's hash must match the card).",
    ),
    out: Path = typer.Option(
        Path("results/conformance/conformance"), help="Output stem: writes .csv and .md."
    ),
    raw: bool = typer.Option(False, "--raw", help="Use the uncalibrated hull."),
    cluster: bool = typer.Option(
        True,
        help="Add a cluster-bootstrap interval over episodes for data sets with an episode "
        "column (pairs of one episode are correlated; Clopper-Pearson treats them as "
        "independent).",
    ),
) -> None:
    """Coverage and set widths per data set and state column.

    Coverage with its Clopper-Pearson 95% interval (and a cluster-bootstrap interval over
    episodes where the data have them), overall and per state column, for each data set (and
    the held-out part of D with --heldout); writes OUT.csv and OUT.md.
    """
    from percorr.contracts import (
        SHIPPED_CONTRACTS,
        ContractSplit,
        load_contract,
        load_contract_card,
        load_dataset,
        load_default_contract,
        split_dataset,
    )
    from percorr.experiment.conformance_report import conformance_report

    paths = [*data, *(files or [])]
    if not paths and heldout is None:
        fail("give at least one data set (or --heldout D.parquet)")
    if contract in SHIPPED_CONTRACTS:
        est = load_default_contract(contract)
        card: dict[str, object] | None = load_contract_card(contract)
    else:
        est = load_contract(Path(contract))
        card_path = Path(contract).with_suffix(".json")
        card = json.loads(card_path.read_text(encoding="utf-8")) if card_path.is_file() else None
    if raw is False and est.quantile is None:
        fail("the contract is not calibrated; pass --raw")
    sets = {}
    if heldout is not None:
        if card is None:
            fail("--heldout needs the contract's card (its split and seed)")
        assert card is not None
        if card.get("data_sha256") != file_sha256(heldout):
            fail(
                f"{heldout} is not the D this contract was fitted on (sha256 differs from its "
                "card): its 'held-out' pairs would not be held out"
            )
        sp = card["split"]
        assert isinstance(sp, dict)
        spec = ContractSplit(test=sp["test"], cal=sp["cal"], val=sp["val"])
        ds = load_dataset(heldout).select_state(est.x_names)
        grouped = sp.get("by") == "groups"  # cards without "by": rows
        parts = split_dataset(ds, spec, int(sp["seed"]), by="groups" if grouped else "rows")
        sets["D (held-out test)"] = parts.test
    for p in paths:
        label = _dataset_label(p)
        if label in sets:
            fail(f"two data sets are both named {label!r}")
        sets[label] = load_dataset(p)
    level = est.confidence_level
    name = contract if contract in SHIPPED_CONTRACTS else Path(contract).name
    rows = conformance_report(
        est,
        sets,
        out,
        title=f"Conformance of contract {name} ({est.kind}, "
        + ("raw hull" if raw else f"calibrated to {level}")
        + ")",
        notes="Coverage: the true state inside the set (all columns, then each column alone), "
        "with a Clopper-Pearson 95 % interval. Width: mean box side in state units (rad, m); "
        "d_F sides opened at the 100 m cap (the set reaches 1000 m, 'possibly out of view') "
        "are counted apart: the width shown is over the sets not opened, with the share "
        "opened in brackets. Clopper-Pearson treats pairs as independent; pairs sampled from a "
        "few continuous episodes are not, so the true uncertainty is larger: the cluster "
        "bootstrap (where shown) resamples whole episodes.",
        calibrated=not raw,
        cluster=cluster,
    )
    from percorr.experiment.conformance_report import markdown_table

    typer.echo(markdown_table(rows))
    typer.echo(f"wrote {out.with_suffix('.csv')} and {out.with_suffix('.md')}")


@command("compare-ppc", panel=DATA)
def compare_ppc(
    out_dir: Path = typer.Option(Path("benchmarks"), help="Where to write the tables."),
    data: Path | None = typer.Option(
        None,
        "--data",
        help="Compare on this data set D instead (ppc_acc_comparison.{csv,md}: the documented "
        "split, held-out test part of D only) and print the shipped-default choice.",
    ),
    n: int = typer.Option(5000, help="Synthetic pairs."),
    seed: int = typer.Option(0, help="Seed of the synthetic data, the split and the fits."),
    confidence_level: float = typer.Option(0.9, help="Target coverage of the calibrated sets."),
    quick: bool = typer.Option(False, help="Tiny budgets (a smoke test, not results)."),
    torchbnn: bool = typer.Option(True, help="Train the torchbnn peer side by side."),
    save_contracts: Path | None = typer.Option(
        None, help="Also save every fitted contract into this folder."
    ),
) -> None:
    """Compare every contract estimator, calibrated and not.

    On synthetic data with a Theorem 1 check (ppc_comparison, ppc_torchbnn, ppc_theorem1), or
    with --data on the held-out test part of D.
    """
    from percorr.contracts.fitting import environment_recorded

    if data is not None:
        from percorr.studies.ppc_acc import run_acc_comparison

        with environment_recorded():  # percorr's D has E; the tables say which estimator uses it
            _, choice = run_acc_comparison(
                data,
                out_dir,
                seed=seed,
                confidence_level=confidence_level,
                overrides={"epochs": 3} if quick else None,
                contracts_dir=save_contracts,
                log=lambda m: typer.echo(m, err=True),
            )
        typer.echo((out_dir / "ppc_acc_comparison.md").read_text(encoding="utf-8"))
        typer.echo(f"shipped default by the rule: {choice['method']} ({choice['preset']})")
        return
    from percorr.studies.ppc_compare import run_comparison

    if n < 100:
        fail(f"--n must be at least 100, got {n}")
    with environment_recorded():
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
