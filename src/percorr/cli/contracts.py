"""``percorr fit-ppc``: fit a perception contract on a data set of pairs (the commands that
measure and compare contracts are in :mod:`percorr.cli.conformance`)."""

from __future__ import annotations

import json
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

from percorr.cli._app import DATA, command, fail, parse_names
from percorr.util.files import file_sha256, write_json

if TYPE_CHECKING:
    from percorr.contracts import ContractTransform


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

    Saves the contract (.pt) and, with --card, its JSON card. It reads every y column of D
    (h's confidence columns too, which percorr collect logs unless --no-confidence) unless
    --inputs names some. The shipped default is rebuilt with the command in its card
    (src/percorr/data/contracts/default.json), from D20k.parquet (its collect command is in
    benchmarks/selection_rule.md); the bnn contract (the default before) from the output of
    percorr collect (in the repository root) with: percorr fit-ppc D.parquet --method bnn
    --preset default --state theta,d_L,d_F --split default --split-by rows --seed 0
    --confidence-level 0.9 --inputs y_theta,y_d_L,y_d_F --out src/percorr/data/contracts/bnn.pt
    --card src/percorr/data/contracts/bnn.json (its card records the command of a D without the
    confidence columns, from before --split-by and --inputs).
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
            data_sha256=file_sha256(data),
            n_pairs=len(ds),
            command=cmd,
            file_sha256=file_sha256(out),
            system=system,
        )
        write_json(card, body, indent=2)
        typer.echo(f"wrote {card}")


def _split_text(spec: object) -> str:
    d = spec.to_dict()  # type: ignore[attr-defined]
    return f"test={d['test']:g},cal={d['cal']:g},val={d['val']:g}"
