"""``percorr fit-ppc``, ``percorr conformance``, ``percorr conformance-report`` and
``percorr compare-ppc``: fit perception contracts, and measure and compare them."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from percorr.cli._app import DATA, command, fail, parse_names
from percorr.util.files import write_json


def _sha256(path: Path) -> str:
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


@command("fit-ppc", panel=DATA)
def fit_ppc(
    data: Path = typer.Argument(..., help="Data set D (Parquet, percorr.dataset schema)."),
    out: Path = typer.Option(..., "--out", help="Contract file to write."),
    method: str = typer.Option("bnn", help="bnn, mc_dropout, ensemble or cqr."),
    preset: str = typer.Option(
        "default", help="default, paper or fast (bnn paper = the paper's recipe exactly)."
    ),
    state: str = typer.Option(
        "", help="Comma-separated state columns the contract covers (default: all x columns)."
    ),
    split: str = typer.Option(
        "",
        help="Documented split of D: 'default' (test=0.1,cal=0.15,val=0.15, train the rest) or "
        "e.g. 'test=0.1,cal=0.15,val=0.15'. Fits on train, monitors val, calibrates on cal and "
        "reports the conformance on test. Without it: --cal-fraction.",
    ),
    card: Path | None = typer.Option(
        None, "--card", help="Also write the JSON card (needs --split)."
    ),
    cal_fraction: float = typer.Option(
        0.2, help="Without --split: fraction held out for calibration (0 = no calibration)."
    ),
    confidence_level: float = typer.Option(0.9, help="Target coverage of the calibrated set."),
    epochs: int = typer.Option(0, help="Override the preset's number of epochs (0 = keep)."),
    seed: int = typer.Option(0, help="Seed for the split, the weights and the sample banks."),
) -> None:
    """Fit and calibrate a preimage perception contract on D.

    Saves the contract (.pt) and, with --card, its JSON card. The shipped default contract is
    rebuilt from the output of percorr collect (in the repository root) with: percorr fit-ppc
    D.parquet --method bnn --preset default --state theta,d_L,d_F --split default --seed 0
    --confidence-level 0.9 --out src/percorr/data/contracts/default.pt --card
    src/percorr/data/contracts/default.json (the command is also in the card).
    """
    from percorr.contracts import load_dataset, make_estimator, save_contract
    from percorr.rng import make_rng

    if not 0.0 <= cal_fraction < 1.0:
        fail(f"--cal-fraction must be in [0, 1), got {cal_fraction}")
    if card is not None and not split:
        fail("--card needs --split (the card reports the held-out conformance of the split)")
    ds = load_dataset(data)
    cols = parse_names(state)
    if cols:
        ds = ds.select_state(cols)
    overrides = {"epochs": epochs} if epochs > 0 else {}
    if split:
        _fit_split(ds, data, out, card, method, preset, split, confidence_level, overrides, seed)
        return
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
    _with_progress(est, f"fit {method}")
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


def _with_progress(est: object, label: str) -> None:
    """Show training progress (epochs) on stderr through the estimator's epoch hook."""
    from percorr.util.progress import Progress

    total = int(est.config.epochs)  # type: ignore[attr-defined]
    bar = Progress(total, label)

    def hook(epoch: int, params: object) -> None:
        if epoch == 0:
            bar.__enter__()
            return
        bar.update(epoch)
        if epoch == total:
            bar.__exit__(None, None, None)

    est.epoch_hook = hook  # type: ignore[attr-defined]


def _fit_split(
    ds: object,
    data: Path,
    out: Path,
    card: Path | None,
    method: str,
    preset: str,
    split: str,
    confidence_level: float,
    overrides: dict[str, int],
    seed: int,
) -> None:
    from percorr.contracts import (
        D_SPLIT,
        ContractSplit,
        PairDataset,
        contract_card,
        make_estimator,
        save_contract,
        split_dataset,
    )
    from percorr.contracts import fitting as fitting_mod

    assert isinstance(ds, PairDataset)
    spec = D_SPLIT if split == "default" else ContractSplit.parse(split)
    parts = split_dataset(ds, spec, seed)
    make_estimator(method, preset, **overrides)  # fail early on a bad method or preset
    typer.echo(
        f"fitting {method} ({preset}) on {len(parts.train)} pairs (val {len(parts.val)}, "
        f"cal {len(parts.cal)}, test {len(parts.test)}): y={list(ds.y_names)} -> "
        f"x={list(ds.x_names)}" + (f" (+ e={list(ds.e_names)})" if ds.e_names else ""),
        err=True,
    )
    fitted = fitting_mod.fit_on_split(
        parts,
        method,
        preset,
        confidence_level=confidence_level,
        overrides=overrides,
        on_estimator=lambda est: _with_progress(est, f"fit {method}"),
    )
    est = fitted.estimator
    save_contract(est, out)
    rep = fitted.heldout
    typer.echo(
        f"trained in {est.fit_seconds:.1f} s (best validation epoch {est.best_epoch}); "
        f"calibrated on {len(parts.cal)} pairs, q = {est.quantile:.4g} std; held-out test: "
        f"{rep.summary()}; wrote {out}"
    )
    if card is not None:
        split_arg = "default" if split == "default" else _split_text(spec)
        cmd = (
            f"percorr fit-ppc {data.name} --method {method} --preset {preset} "
            f"--state {','.join(ds.x_names)} --split {split_arg} --seed {seed} "
            f"--confidence-level {confidence_level:g}"
            + (f" --epochs {overrides['epochs']}" if overrides else "")
            + f" --out {out} --card {card}"
        )
        body = contract_card(
            fitted,
            name=out.stem,
            data_name=data.name,
            data_sha256=_sha256(data),
            n_pairs=len(ds),
            command=cmd,
            file_sha256=_sha256(out),
        )
        write_json(card, body, indent=2)
        typer.echo(f"wrote {card}")


def _split_text(spec: object) -> str:
    d = spec.to_dict()  # type: ignore[attr-defined]
    return f"test={d['test']:g},cal={d['cal']:g},val={d['val']:g}"


@command("conformance", panel=DATA)
def conformance_cmd(
    contract: Path = typer.Argument(..., help="Contract file from fit-ppc."),
    data: Path = typer.Argument(..., help="Held-out data set (Parquet)."),
    raw: bool = typer.Option(False, "--raw", help="Use the uncalibrated hull."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
) -> None:
    """Coverage and size of a contract's sets on a data set.

    Coverage with its Clopper-Pearson 95% interval, overall and per state column, and the mean
    set size and widths.
    """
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
    rep = conformance(est.predict_set(ds.Y, calibrated=calibrated), ds.X, transform=est.transform)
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
                    "open_share": dict(zip(rep.names, rep.open_share.tolist(), strict=True)),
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
        "default", help="A shipped contract (default, paper_bnn) or a contract file."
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
) -> None:
    """Coverage and set widths per data set and state column.

    Coverage with its Clopper-Pearson 95% interval, overall and per state column, for each
    data set (and the held-out part of D with --heldout); writes OUT.csv and OUT.md.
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
        if card.get("data_sha256") != _sha256(heldout):
            fail(
                f"{heldout} is not the D this contract was fitted on (sha256 differs from its "
                "card): its 'held-out' pairs would not be held out"
            )
        sp = card["split"]
        assert isinstance(sp, dict)
        spec = ContractSplit(test=sp["test"], cal=sp["cal"], val=sp["val"])
        ds = load_dataset(heldout).select_state(est.x_names)
        sets["D (held-out test)"] = split_dataset(ds, spec, int(sp["seed"])).test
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
        "opened in brackets. The intervals treat pairs as independent; pairs sampled from a few "
        "continuous episodes are not, so the true uncertainty is larger.",
        calibrated=not raw,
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
    if data is not None:
        from percorr.studies.ppc_acc import run_acc_comparison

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
