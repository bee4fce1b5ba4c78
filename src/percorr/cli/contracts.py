"""``percorr fit-ppc``, ``percorr conformance``, ``percorr conformance-report`` and
``percorr compare-ppc``: fit perception contracts, and measure and compare them."""

from __future__ import annotations

import json
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

from percorr.cli._app import DATA, command, fail, parse_names
from percorr.util.files import write_json

if TYPE_CHECKING:
    from percorr.contracts import ContractTransform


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
    split_by: str = typer.Option(
        "auto",
        help="rows, episode or auto: auto cuts whole episodes when D has an episode column "
        "(pairs of one episode are correlated; a row-wise split puts them in train and test "
        "alike), rows otherwise. The shipped contracts were fitted with rows.",
    ),
    column_scale: str = typer.Option(
        "shared",
        help="shared (one conformal inflation for every state column, as the shipped "
        "contracts) or per-column (each column's score normalised first, so no column is "
        "over-covered to pay for another).",
    ),
    no_lead: str = typer.Option(
        "",
        help="The 'no lead' handling for gap columns of any name: Y:X[:CAP[:SENTINEL]], e.g. "
        "gap_obs:gap:80:500 (the observation column Y reports SENTINEL when nothing is seen; "
        "Y and the state column X are capped at CAP). Default: auto, which knows only the "
        "names y_d_F / d_F (cap 100 m, sentinel 1000 m); 'none' turns it off.",
    ),
    system: str = typer.Option(
        "",
        help="The system the contract is for, recorded in the card: 'acc' (percorr's: 3.5 m "
        "lane, 4.79 m car, 100 m sensor, no lead = 1000 m) or a JSON file of a SystemSpec.",
    ),
    inputs: str = typer.Option(
        "",
        help="Comma-separated y columns the contract reads (default: all of D's), e.g. "
        "y_theta,y_d_L,y_d_F to leave out the confidence columns of collect --confidence.",
    ),
    score: str = typer.Option(
        "additive",
        help="additive or normalized (the miss divided by the raw set's half-width, so sets "
        "grow with the estimator's own uncertainty); normalized needs --column-scale per-column.",
    ),
    groups: int = typer.Option(
        1, help="Calibrate this many groups (cut by the raw set's size) each on its own."
    ),
    cluster_level: float = typer.Option(
        0.0,
        help="Calibrate over episodes: with probability this level, a new episode has at "
        "least --confidence-level of its pairs covered (0 = over pairs; needs --column-scale "
        "per-column and D's episodes).",
    ),
) -> None:
    """Fit and calibrate a preimage perception contract on D.

    Saves the contract (.pt) and, with --card, its JSON card. The shipped default contract is
    rebuilt from the output of percorr collect (in the repository root) with: percorr fit-ppc
    D.parquet --method bnn --preset default --state theta,d_L,d_F --split default --split-by
    rows --seed 0 --confidence-level 0.9 --out src/percorr/data/contracts/default.pt --card
    src/percorr/data/contracts/default.json (its card records the command without --split-by,
    which was then the only way).
    """
    from percorr.contracts import load_dataset, make_estimator, save_contract
    from percorr.contracts.fitting import environment_recorded
    from percorr.rng import make_rng

    if not 0.0 <= cal_fraction < 1.0:
        fail(f"--cal-fraction must be in [0, 1), got {cal_fraction}")
    if card is not None and not split:
        fail("--card needs --split (the card reports the held-out conformance of the split)")
    scale = _column_scale(column_scale)
    calibration = _calibration(score, groups, cluster_level, scale)
    ds = load_dataset(data)
    cols = parse_names(state)
    if cols:
        ds = ds.select_state(cols)
    chosen_y = parse_names(inputs)
    if chosen_y:
        missing = [n for n in chosen_y if n not in ds.y_names]
        if missing:
            fail(f"--inputs: D has no y columns {missing} (it has {list(ds.y_names)})")
        ds = ds.select_y(chosen_y)
    if calibration.get("cluster_level") is not None and ds.groups is None:
        fail("--cluster-level needs D's episodes (an episode column)")
    by = _split_by(split_by, ds)
    transform = _no_lead(no_lead, ds)
    spec = _system(system)
    overrides = {"epochs": epochs} if epochs > 0 else {}
    if by == "groups":
        typer.echo(f"splitting D by episode ({ds.n_groups} episodes)", err=True)
    if split:
        _fit_split(
            ds,
            data,
            out,
            card,
            method,
            preset,
            split,
            confidence_level,
            overrides,
            seed,
            by=by,
            transform=transform,
            column_scale=scale,
            system=spec,
            options=_options_text(split_by, column_scale, no_lead, system)
            + _calibration_text(inputs, score, groups, cluster_level),
            calibration=calibration,
        )
        return
    est = make_estimator(method, preset, **overrides)
    rng = make_rng(seed)
    if cal_fraction > 0:
        train, cal = ds.split(
            (1.0 - cal_fraction, cal_fraction), rng, by="groups" if by == "groups" else "rows"
        )
    else:
        train, cal = ds, None
    typer.echo(
        f"fitting {method} ({preset}) on {len(train)} pairs: y={list(ds.y_names)} -> "
        f"x={list(ds.x_names)}" + _environment_note(est, ds.e_names),
        err=True,
    )
    if getattr(est.config, "keep_best", False):
        typer.echo(
            "no --split, so no validation pairs: the preset's keep_best keeps the last epoch",
            err=True,
        )
    _with_progress(est, f"fit {method}")
    with environment_recorded(), warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="keep_best=True", category=UserWarning)
        est.fit(
            train.Y,
            train.X,
            train.E,
            rng=rng,
            y_names=ds.y_names,
            x_names=ds.x_names,
            e_names=ds.e_names,
            transform=transform,
        )
    msg = f"trained in {est.fit_seconds:.1f} s"
    if cal is not None:
        extra = dict(calibration)
        if extra.get("cluster_level") is not None:
            extra["clusters"] = cal.groups
        est.conformalize(
            cal.Y,
            cal.X,
            confidence_level=confidence_level,
            column_scale=scale,
            rng=make_rng(seed + 1),
            **extra,
        )
        msg += f"; calibrated on {len(cal)} pairs, q = {est.quantile:.4g} std"
    save_contract(est, out)
    typer.echo(f"{msg}; wrote {out}")


def _environment_note(est: object, e_names: Sequence[str]) -> str:
    """What the fit does with D's environment columns, for the progress line."""
    if not e_names:
        return ""
    if getattr(getattr(est, "config", None), "predict_env", False):
        return f" (+ e={list(e_names)} as an extra output)"
    return f" (e={list(e_names)} not used: the set depends on y alone)"


def _split_by(value: str, ds: object) -> str:
    """``rows`` or ``groups`` from --split-by and whether D has episodes."""
    from percorr.contracts import PairDataset

    assert isinstance(ds, PairDataset)
    if value not in ("auto", "rows", "episode"):
        fail(f"--split-by must be auto, rows or episode, got {value!r}")
    if value == "episode" and ds.groups is None:
        fail("--split-by episode needs an episode column in D (or the metadata's groups)")
    if value == "rows" or ds.groups is None:
        return "rows"
    return "groups"


def _column_scale(value: str) -> str:
    if value not in ("shared", "per-column"):
        fail(f"--column-scale must be shared or per-column, got {value!r}")
    return value.replace("-", "_")


def _no_lead(value: str, ds: object) -> ContractTransform | None:
    """The transform from --no-lead (``None``: the estimators' auto)."""
    from percorr.contracts import ContractTransform, PairDataset
    from percorr.types import NO_LEAD_DISTANCE, SENSOR_RANGE

    assert isinstance(ds, PairDataset)
    if not value:
        return None
    if value == "none":
        return ContractTransform.identity()
    parts = value.split(":")
    if len(parts) not in (2, 3, 4):
        fail(f"--no-lead must be Y:X[:CAP[:SENTINEL]], got {value!r}")
    try:
        cap = float(parts[2]) if len(parts) > 2 else SENSOR_RANGE
        sentinel = float(parts[3]) if len(parts) > 3 else NO_LEAD_DISTANCE
    except ValueError:
        fail(f"--no-lead: CAP and SENTINEL must be numbers, got {value!r}")
    tf = ContractTransform.no_lead(parts[0] or None, parts[1] or None, cap, sentinel)
    tf.check(ds.y_names, ds.x_names)
    return tf


def _system(value: str) -> dict[str, object] | None:
    """The card's system record from --system."""
    from percorr.runtime.system import SystemSpec, resolve_system

    if not value:
        return None
    p = Path(value)
    if p.suffix == ".json":
        if not p.is_file():
            fail(f"--system file not found: {p}")
        return SystemSpec.from_dict(json.loads(p.read_text(encoding="utf-8"))).to_dict()
    return resolve_system(value).to_dict()


def _calibration(score: str, groups: int, cluster_level: float, scale: str) -> dict[str, Any]:
    """conformalize's keywords from --score, --groups and --cluster-level (checked)."""
    if score not in ("additive", "normalized"):
        fail(f"--score must be additive or normalized, got {score!r}")
    if groups < 1:
        fail(f"--groups must be >= 1, got {groups}")
    if not 0.0 <= cluster_level < 1.0:
        fail(f"--cluster-level must be in [0, 1), got {cluster_level}")
    out: dict[str, Any] = {}
    if score != "additive":
        out["score"] = score
    if groups != 1:
        out["groups"] = groups
    if cluster_level > 0.0:
        out["cluster_level"] = cluster_level
    if out and scale != "per_column":
        fail("--score normalized, --groups and --cluster-level need --column-scale per-column")
    return out


def _calibration_text(inputs: str, score: str, groups: int, cluster_level: float) -> str:
    """The calibration options that are not the defaults, for the card's command."""
    out = f" --inputs {inputs}" if inputs else ""
    if score != "additive":
        out += f" --score {score}"
    if groups != 1:
        out += f" --groups {groups}"
    if cluster_level > 0.0:
        out += f" --cluster-level {cluster_level:g}"
    return out


def _options_text(split_by: str, column_scale: str, no_lead: str, system: str) -> str:
    """The non-default options, as they go into the card's command."""
    out = ""
    if split_by != "auto":
        out += f" --split-by {split_by}"
    if column_scale != "shared":
        out += f" --column-scale {column_scale}"
    if no_lead:
        out += f" --no-lead {no_lead}"
    if system:
        out += f" --system {system}"
    return out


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
    *,
    by: str = "rows",
    transform: ContractTransform | None = None,
    column_scale: str = "shared",
    system: dict[str, object] | None = None,
    options: str = "",
    calibration: dict[str, Any] | None = None,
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
    parts = split_dataset(ds, spec, seed, by="groups" if by == "groups" else "rows")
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
        transform=transform,
        column_scale="per_column" if column_scale == "per_column" else "shared",
        calibration=calibration,
    )
    est = fitted.estimator
    save_contract(est, out)
    rep = fitted.heldout
    cluster = ""
    if fitted.heldout_cluster_ci is not None:
        lo, hi = fitted.heldout_cluster_ci
        cluster = f", over {parts.test.n_groups} test episodes [{lo:.3f}, {hi:.3f}]"
    per = ", ".join(f"{n} {v:.3f}" for n, v in zip(rep.names, rep.per_dim, strict=True))
    typer.echo(
        f"trained in {est.fit_seconds:.1f} s (best validation epoch {est.best_epoch}); "
        f"calibrated on {len(parts.cal)} pairs, q = {est.quantile:.4g} std; held-out test: "
        f"{rep.summary()}{cluster}; per column {per}; wrote {out}"
    )
    if card is not None:
        split_arg = "default" if split == "default" else _split_text(spec)
        cmd = (
            f"percorr fit-ppc {data.name} --method {method} --preset {preset} "
            f"--state {','.join(ds.x_names)} --split {split_arg} --seed {seed} "
            f"--confidence-level {confidence_level:g}"
            + (f" --epochs {overrides['epochs']}" if overrides else "")
            + options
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
            system=system,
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

    Coverage with its Clopper-Pearson 95% interval (and, for a data set with an episode column,
    a cluster-bootstrap interval over its episodes), overall and per state column, and the mean
    set widths: for a column whose sets open to the 'no lead' sentinel (the gap), over the sets
    not opened, with the share opened.
    """
    from percorr.contracts import cluster_bootstrap, conformance, load_contract, load_dataset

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
        if card.get("data_sha256") != _sha256(heldout):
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
