"""On-policy rounds in percorr's own world: the corrected ACC loop logs the pairs it visits.

A contract is calibrated for the states of the loop that collected its data (``percorr collect``:
the controller on the true state, with excitation). The corrected loop drives differently (it
acts on the riskiest state of each set), and the coverage that matters is on the states *it*
visits. :func:`run_acc_rounds` applies :func:`percorr.contracts.onpolicy.on_policy_rounds` to
percorr's world:

1. round 0: fit a contract on D (the recipe of :class:`AccRoundsConfig`: an estimator, an
   episode-wise split, per-column inflation);
2. round ``r``: the corrected loop (``corrector``, optionally behind the monitor) drives the
   development grid (:func:`~percorr.experiment.corrector_runs.development_grid`: contract
   weathers, never W1-W6) with the seeds of round ``r``; every ``log_every`` steps of every
   running scene gives a pair ``(y, x, e)`` in D's schema, with h's own observation (never
   the corrected one) as ``y`` and the scene as its episode; the contract of round ``r - 1`` is
   measured on them before they enter the fit, then refitted on D and all pairs so far;
3. the last contract drives once more, on seeds of its own, and is measured there;
4. (``compare_first``) the contract of round 0 drives on those same seeds too, so that the
   first and the last contract are compared on the same scenes: closed-loop coverage of each,
   and McNemar's exact test of their safe scenes.

Each round's record holds the closed-loop coverage (Clopper-Pearson and a cluster bootstrap over
the scenes), the held-out coverage the fit reported beside it, and the loop's safety on the
development grid (scenes that finished without a violation). Seeds: round ``r`` runs the scenes
with ``seed_base + 100 * r + k`` for ``k < seeds``, so no two rounds share a scene's random
streams.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from percorr.contracts.dataset import PairDataset
from percorr.contracts.fitting import ContractSplit, FittedContract, fit_on_split, split_dataset
from percorr.contracts.io import load_contract, save_contract
from percorr.contracts.onpolicy import RoundRecord, closed_loop_coverage, on_policy_rounds
from percorr.contracts.sets import Contract
from percorr.errors import ConfigError
from percorr.experiment.collect import E_COLUMNS, track_ids
from percorr.experiment.evaluate import ScenarioResult, evaluate
from percorr.experiment.loops import CORRECTORS, make_corrected_loop
from percorr.experiment.over_seeds import good, paired
from percorr.experiment.runner import EpisodeLog
from percorr.sim.scenario import Scenario
from percorr.sim.weather import resolve_weather
from percorr.types import STATE_NAMES
from percorr.util.files import float_from_json, write_json

__all__ = ["AccRoundsConfig", "deployed_pairs", "round_seeds", "rounds_table", "run_acc_rounds"]

CONTRACT_STATE = ("theta", "d_L", "d_F")


@dataclass(frozen=True)
class AccRoundsConfig:
    """The rounds' settings (module docstring)."""

    rounds: int = 2
    corrector: str = "value"  # the corrector that drives the deployed loop
    monitor: bool = False
    seeds: int = 1  # per round; every development scene with each
    seed_base: int = 500
    log_every: int = 10  # [steps] between logged pairs (0.5 s)
    method: str = "cqr"
    preset: str = "default"
    epochs: int | None = None  # None: the preset's
    column_scale: str = "per_column"
    split_seed: int = 0
    confidence_level: float = 0.9
    compare_first: bool = True  # also run the round-0 contract on the last round's seeds

    def __post_init__(self) -> None:
        if self.rounds < 0:
            raise ConfigError(f"rounds must be >= 0, got {self.rounds}")
        if self.corrector not in CORRECTORS:
            raise ConfigError(
                f"unknown corrector {self.corrector!r}; known: {', '.join(CORRECTORS)}"
            )
        if self.seeds < 1 or self.log_every < 1:
            raise ConfigError("seeds and log_every must be >= 1")
        if self.column_scale not in ("shared", "per_column"):
            raise ConfigError("column_scale must be shared or per_column")


def round_seeds(cfg: AccRoundsConfig, r: int) -> list[int]:
    """The scene seeds of round ``r`` (module docstring)."""
    return [cfg.seed_base + 100 * r + k for k in range(cfg.seeds)]


def deployed_pairs(
    batch: Sequence[Scenario],
    log: EpisodeLog,
    template: PairDataset,
    log_every: int,
) -> PairDataset:
    """The pairs of a corrected run in ``template``'s columns (D's schema): ``y`` is h's
    observation as the contract read it (the log's ``y_h``), ``x`` the true state, ``e`` the
    scene's weather and track id; one group per scene."""
    if "y_h" not in log.extras:
        raise ConfigError("the run's log holds no y_h (h's observation): run a corrected loop")
    y_h = log.extras["y_h"]
    if y_h.shape[-1] != len(template.y_names):
        raise ConfigError(
            f"the loop's observations have {y_h.shape[-1]} columns, D's y has "
            f"{len(template.y_names)} ({list(template.y_names)}): select D's y columns first"
        )
    if tuple(template.x_names) != STATE_NAMES or tuple(template.e_names) != E_COLUMNS:
        raise ConfigError("the template must be a data set in percorr collect's schema")
    ids = template.info.get("track_ids", {})
    by_name = {str(v): int(k) for k, v in ids.items()} if ids else {}
    steps = np.arange(log.running.shape[0])
    keep = (steps % log_every == 0)[:, None] & log.running
    ts, bs = np.nonzero(keep)
    order = np.lexsort((ts, bs))  # scene by scene, in time order
    ts, bs = ts[order], bs[order]
    if ts.size == 0:
        raise ConfigError("the deployed loop logged no pairs")
    params = np.array([resolve_weather(sc.weather).params() for sc in batch])
    fallback_ids = track_ids([sc.track for sc in batch])
    tid = np.array(
        [float(by_name.get(sc.track, fallback_ids[sc.track])) for sc in batch], dtype=np.float64
    )
    E = np.column_stack([params[bs], tid[bs]])
    return PairDataset(
        y_h[ts, bs],
        log.x[ts, bs],
        E,
        template.y_names,
        template.x_names,
        template.e_names,
        dict(template.units),
        {"origin": "deployed corrected loop"},
        bs.astype(np.int64),
    )


def _fit(data: PairDataset, cfg: AccRoundsConfig) -> FittedContract:
    parts = split_dataset(
        data.select_state(CONTRACT_STATE), ContractSplit(), cfg.split_seed, by="groups"
    )
    overrides = {} if cfg.epochs is None else {"epochs": int(cfg.epochs)}
    return fit_on_split(
        parts,
        cfg.method,
        cfg.preset,
        confidence_level=cfg.confidence_level,
        overrides=overrides,
        column_scale=cfg.column_scale,  # type: ignore[arg-type]
    )


def run_acc_rounds(
    data: PairDataset,
    scenarios: Sequence[Scenario],
    cfg: AccRoundsConfig,
    out: Path,
    *,
    log: Callable[[str], None] | None = None,
) -> tuple[Contract, list[RoundRecord], list[dict[str, Any]]]:
    """The rounds (module docstring) on ``scenarios``; writes ``out/round_<r>.pt`` (each
    round's contract) and ``out/rounds.json``. Returns the last contract, the round records and
    per round the deployed loop's safety."""
    if data.groups is None:
        raise ConfigError("D needs its episode column (percorr collect writes one)")
    say = log or (lambda _m: None)
    out.mkdir(parents=True, exist_ok=True)
    y_names = ("y_theta", "y_d_L", "y_d_F")
    initial = data.select_y(y_names)
    safety: list[dict[str, Any]] = []
    runs: list[list[ScenarioResult]] = []

    def fit(ds: PairDataset, r: int) -> FittedContract:
        fitted = _fit(ds, cfg)
        save_contract(fitted.estimator, out / f"round_{r}.pt")
        say(f"round {r}: fitted on {len(ds)} pairs, held-out {fitted.heldout.coverage:.3f}")
        return fitted

    def drive(contract: Contract, r: int, name: str) -> PairDataset:
        seeds = round_seeds(cfg, r)
        loop = make_corrected_loop(cfg.corrector, contract, monitor=cfg.monitor)
        loop.observer.name = name
        rows, run_log = evaluate(scenarios, loop.observer, loop.make_controller, seeds=seeds)
        batch = [sc for _ in seeds for sc in scenarios]
        runs.append(rows)
        safety.append(_safety(rows))
        say(f"{name}: safe in {safety[-1]['safe']} of {len(rows)} scenes")
        return deployed_pairs(batch, run_log, initial, cfg.log_every)

    contract, records = on_policy_rounds(
        initial, fit, lambda c, r: drive(c, r, f"round {r}"), cfg.rounds, log=say
    )
    payload: dict[str, Any] = {
        "config": asdict(cfg),
        "scenarios": [sc.name for sc in scenarios],
        "rounds": [{**rec.as_dict(), **s} for rec, s in zip(records, safety, strict=True)],
    }
    if cfg.compare_first and cfg.rounds >= 1:
        first = load_contract(out / "round_0.pt")
        last_rows = runs[-1]
        pairs = drive(first, cfg.rounds + 1, "round 0's contract on the last round's seeds")
        cov = closed_loop_coverage(first, pairs)
        test = paired(last_rows, runs[-1])
        payload["first_on_last_seeds"] = {
            "closed_loop": cov.as_dict(),
            **safety[-1],
            "last_vs_first": test,
        }
        say(
            f"on the same scenes: the last contract safe in {safety[-2]['safe']}, round 0's in "
            f"{safety[-1]['safe']} (only the last {test['a_only']}, only round 0's "
            f"{test['b_only']}, p = {test['p_value']:.3g}); round 0's coverage {cov.text()}"
        )
    write_json(out / "rounds.json", payload)
    return contract, records, safety[: len(records)]


def _safety(rows: Sequence[ScenarioResult]) -> dict[str, Any]:
    """Counts of a deployment; ``safe``: finished without a violation (Table I's tick)."""
    ok = [good(x) for x in rows]
    return {
        "seeds": sorted({int(x.seed) for x in rows}),
        "scenes": len(rows),
        "safe": int(sum(ok)),
        "safe_by_scene": ok,
        "collisions": int(sum(x.violation == "collision" for x in rows)),
        "lane_departures": int(sum(x.violation == "lane_departure" for x in rows)),
    }


def rounds_table(payload: dict[str, Any]) -> str:
    """Markdown for ``rounds.json``: a row per deployment, and the round-0 contract on the
    last round's scenes when it was run."""
    lines = [
        "| round | contract | held-out coverage | closed-loop coverage [Clopper-Pearson] | "
        "cluster bootstrap (scenes) | theta / d_L / d_F | pairs | safe scenes |",
        "|---|---|---|---|---|---|---|---|",
    ]
    rows = [(f"round {r['round'] - 1}", r["round"], r) for r in payload["rounds"]]
    first = payload.get("first_on_last_seeds")
    if first is not None:
        held0 = payload["rounds"][0].get("heldout")  # the round-0 fit's, as in the first row
        rows.append(("round 0", payload["rounds"][-1]["round"], {**first, "heldout": held0}))
    for name, r, rec in rows:
        cl = rec["closed_loop"]
        held = rec.get("heldout") or {}
        boot = cl.get("ci95_cluster_bootstrap")
        per = cl["per_column"]
        lines.append(
            f"| {r} | {name} | {float_from_json(held.get('coverage')):.3f} | {cl['coverage']:.3f} "
            f"[{cl['ci95'][0]:.3f}, {cl['ci95'][1]:.3f}] | "
            + (f"[{boot[0]:.3f}, {boot[1]:.3f}]" if boot else "-")
            + f" | {per['theta']:.3f} / {per['d_L']:.3f} / {per['d_F']:.3f} | {cl['n']} | "
            f"{rec['safe']} of {rec['scenes']} |"
        )
    if first is not None:
        t = first["last_vs_first"]
        lines += [
            "",
            f"On the last round's {t['pairs']} scenes: safe only with the last contract "
            f"{t['a_only']}, only with round 0's {t['b_only']} (McNemar exact p = "
            f"{t['p_value']:.3g}).",
        ]
    return "\n".join(lines) + "\n"
