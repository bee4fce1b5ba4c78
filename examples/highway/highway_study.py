"""The highway-env case study end to end: data, contract, on-policy rounds, correctors in the loop.

The system (road, traffic, perception, controller, invariant set) is in ``highway_system.py``;
this file is what a researcher would write around percorr for it:

1. **Data** (:func:`collect`): episodes in random weathers driven by the controller on the
   true state, with excitation (a lateral reference that jumps within +-1.2 m, a set speed in
   15-35 m/s and a time gap in 0.6-2 s per episode); every second step a pair
   ``(y, x = (theta, d_L, d_F), e = (fog, rain))`` with its episode as the group.
2. **Contract** (:func:`fit`): percorr's CQR estimator through ``fit_on_split`` on an
   **episode-wise** split (test 15 %, calibration 20 %, validation 15 %), the "no lead" handling
   named explicitly (``ContractTransform.no_lead``) and the conformal inflation **per column**
   (``column_scale="per_column"``), at confidence 0.9.
3. **On-policy rounds** (``percorr.contracts.on_policy_rounds``): deploy the correctors with the
   last contract (the same number of episodes for each corrector that is evaluated), measure
   the contract's coverage on the pairs of that loop, add the pairs, refit; ``--rounds`` times.
4. **Evaluation** (:func:`evaluate`): ``--episodes`` episodes x ``--seeds`` seeds per method,
   the same episode seeds (traffic, weather, perception noise) for every method:

   * ``perfect``: the controller on ``h*`` (the system's own safety);
   * ``raw``: on the perception ``h``;
   * ``paper``: percorr's ``RuntimeCorrector`` with the paper's ``J``
     (``RiskFunction.paper(system=HIGHWAY)``: 4 m lane, 5 m car);
   * ``value`` and ``channelwise``: percorr's ``ValueCorrector``: a risk read off ``R`` (they
     apply: ``R`` is a product of a lateral factor computed for any pedal and a longitudinal
     one computed for any offset in the lane, and the contract's set is a box);
   * ``robust``: percorr's ``RobustCorrector`` with highway-env's kinematics replayed through
     percorr's ``ChassisTracker`` (``KinematicChassis``), straight lanes (``kappa_max = 0``),
     the lead's braking and acceleration bounds of highway-env's IDM (6 and 3 m/s^2).

   * ``monitored``: ``channelwise`` behind percorr's ``ConsistencyMonitor`` on the lateral
     channel only (``check_gap=False``): the monitor moves the gap's set through one step
     assuming one lead that moves continuously, while highway-v0's cars change lanes into and
     out of the ego's lane, so the gap jumps (a cut-in shrinks it by tens of metres in one step)
     and a gap firing would mark a new lead, not a miss. In its fallback mode the set speed is
     capped at 15 m/s (the lowest set speed of the data) and the gap kept 1 s * v_E longer.

   Each episode also counts the steps at which the true gap shrank by more than ``CUT_IN`` in
   one step to less than ``CUT_IN_RANGE`` (another car entered the lane close ahead), and
   whether one of them came in the last 2 s before a collision, so that collisions after a new
   lead's arrival are told apart from the others.

Results: ``<out>/episodes.csv`` (one line per episode and method), ``<out>/rounds.json``,
``<out>/summary.json`` and, with ``--markdown``, the results page (summary and page:
``highway_report.py``).

Run (the numbers of ``benchmarks/highway.md``, the defaults: 100 episodes x 5 seeds per method,
20 episodes per corrector and round, 3 refits; 66 min on one core of the 2-core machine)::

    OMP_NUM_THREADS=1 python examples/highway/highway_study.py --out results/highway \\
        --markdown benchmarks/highway.md

A quicker look (30 episodes x 5 seeds, 10 per corrector and round): add ``--episodes 30
--round-episodes 10``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from highway_report import markdown, summarise, write_episodes
from highway_system import (
    DT,
    HALF_LANE,
    HIGHWAY,
    LEAD_ACCEL,
    LEAD_BRAKE,
    ControllerParams,
    KinematicChassis,
    Memory,
    Perception,
    Scene,
    Weather,
    act,
    check_invariance,
    compute_invariant_set,
    from_controls,
    make_env,
    perfect,
    to_controls,
    update,
)

from percorr.contracts import (
    ContractSplit,
    ContractTransform,
    PairDataset,
    closed_loop_coverage,
    fit_on_split,
    on_policy_rounds,
    split_dataset,
)
from percorr.contracts.estimators import PPCEstimator
from percorr.rng import make_rng
from percorr.runtime import (
    AccContext,
    ChassisTracker,
    ConsistencyMonitor,
    CorrectionPipeline,
    FallbackPolicy,
    GridInvariantSet,
    MonitorConfig,
    MotionBounds,
    RobustConfig,
    RobustCorrector,
    RuntimeCorrector,
    ValueCorrector,
)

METHODS = ("perfect", "raw", "paper", "value", "channelwise", "monitored", "robust")
CORRECTORS = ("paper", "value", "channelwise", "monitored", "robust")
TRANSFORM = ContractTransform.no_lead("y_d_F", "d_F", cap=100.0, sentinel=HIGHWAY.no_lead_distance)
SPLIT = ContractSplit(test=0.15, cal=0.20, val=0.15)
CQR = {"hidden": (64, 64), "epochs": 80, "batch_size": 64, "n_samples": 64}
Y_NAMES = ("y_theta", "y_d_L", "y_d_F")
X_NAMES = ("theta", "d_L", "d_F")
E_NAMES = ("fog", "rain")
LOG_EVERY = 2  # [steps] between logged pairs
CUT_IN = 5.0  # [m] a drop of the true gap in one step larger than this is a new lead
CUT_IN_RANGE = 40.0  # [m] ... when the new lead is this close (a cut-in, not a far car)
CUT_IN_WINDOW = 2.0  # [s] a collision this soon after a cut-in counts as following one


@dataclass(frozen=True)
class StudyConfig:
    duration: float = 30.0  # [s] per episode
    vehicles: int = 15
    data_episodes: int = 150
    round_episodes: int = 20  # per corrector and round
    rounds: int = 3
    episodes: int = 100  # per seed and method
    seeds: int = 5
    epochs: int = CQR["epochs"]  # type: ignore[assignment]
    seed: int = 0  # the contract's split and training


@dataclass
class Episode:
    """One episode of one method."""

    seed: int
    episode: int
    method: str
    fog: float
    rain: float
    safe: bool
    departed: bool
    collided: bool
    distance: float  # [m] along the lane
    steps: int
    covered: int  # steps whose true state lay in the contract's set for h's y
    fallback: int  # steps where no candidate of the set lay in R
    fired: int  # steps at which the consistency monitor fired (monitored only)
    monitor_fallback: int  # steps in the monitor's fallback mode (monitored only)
    cut_ins: int  # steps at which the true gap shrank by more than CUT_IN
    collided_after_cut_in: bool  # a collision within CUT_IN_WINDOW of a cut-in
    seconds: float


def episode_seed(kind: str, seed: int, episode: int) -> int:
    """Disjoint seed ranges: data, on-policy rounds, evaluation."""
    base = {"data": 1_000_000, "round": 2_000_000, "eval": 3_000_000}[kind]
    return base + 10_000 * seed + episode


def weather_of(ep_seed: int) -> Weather:
    u = np.random.default_rng([ep_seed, 0]).random(2)
    return Weather(float(u[0]), float(u[1]))


def correctors(
    contract: PPCEstimator, rset: GridInvariantSet
) -> dict[str, CorrectionPipeline | RobustCorrector]:
    """The correctors of the study, built once per contract (every check runs here)."""
    bounds = MotionBounds(
        kappa_max=0.0,
        lead_brake=LEAD_BRAKE,
        lead_accel=LEAD_ACCEL,
        lead_speed_max=40.0,
        lane_width=HIGHWAY.lane_width,
    )
    monitor = ConsistencyMonitor(
        MonitorConfig(bounds=bounds, check_gap=False, fallback_speed=15.0),
        ChassisTracker(KinematicChassis()),
    )
    return {
        "paper": CorrectionPipeline(RuntimeCorrector(contract, rset, system=HIGHWAY)),
        "value": CorrectionPipeline(
            ValueCorrector(contract, rset, "value", observe=HIGHWAY.observe)
        ),
        "channelwise": CorrectionPipeline(
            ValueCorrector(contract, rset, "channelwise", observe=HIGHWAY.observe)
        ),
        "monitored": CorrectionPipeline(
            ValueCorrector(contract, rset, "channelwise", observe=HIGHWAY.observe),
            monitor=monitor,
        ),
        "robust": RobustCorrector(
            rset, ChassisTracker(KinematicChassis()), RobustConfig(lattice=5, bounds=bounds)
        ),
    }


def run_episode(
    env: Any,
    method: str,
    ep_seed: int,
    *,
    contract: PPCEstimator | None = None,
    runtime: CorrectionPipeline | RobustCorrector | None = None,
    duration: float = 30.0,
    log: bool = False,
    excite: bool = False,
    p: ControllerParams = ControllerParams(),
) -> tuple[Episode, dict[str, np.ndarray]]:
    """One episode; ``log``: also the pairs ``(y, x, e)`` every ``LOG_EVERY`` steps."""
    t0 = time.perf_counter()
    scene = Scene(env)
    scene.reset(ep_seed)
    weather = weather_of(ep_seed)
    perc = Perception(weather, np.random.default_rng([ep_seed, 1]))
    ex = np.random.default_rng([ep_seed, 2])
    d_ref, v_set, time_gap = 0.0, p.v_set, p.time_gap
    if excite:
        v_set, time_gap = float(ex.uniform(15.0, 35.0)), float(ex.uniform(0.6, 2.0))
    mem = Memory.start(1)
    known = AccContext()
    known.reset(1)
    if isinstance(runtime, CorrectionPipeline):
        runtime.reset(1)
    ys, xs = [], []
    covered = fallback = steps = fired = in_fallback = cut_ins = 0
    last_cut_in = -(10**9)
    fallback_now = np.zeros(1, dtype=bool)
    policy = None
    if isinstance(runtime, CorrectionPipeline) and runtime.monitor is not None:
        policy = FallbackPolicy(runtime.monitor.config)
    departed = collided = False
    x = scene.state()
    if isinstance(runtime, RobustCorrector):
        runtime.tracker.reset(np.array([x[2]]))
    for t in range(round(duration / DT)):
        y = perc.observe(x)
        v_e = np.array([x[2]])
        if excite and ex.random() < 0.05:
            d_ref = float(ex.uniform(-1.2, 1.2))
        if log and t % LOG_EVERY == 0:
            ys.append(y)
            xs.append(x[4:7])
        pset = None
        controls = None
        if method == "perfect":
            y_ctl = perfect(x[None])
        elif method == "raw":
            y_ctl = y[None]
        elif isinstance(runtime, CorrectionPipeline):
            step = runtime.step(y[None], known.context(y[None], v_e), v_e)
            y_ctl, pset = step.y_hat, step.raw_set
            fallback += int(step.correction.fallback[0])
            if policy is not None:
                fallback_now = np.asarray(step.fallback_mode)
                fired += int(step.fired[0])  # type: ignore[index]
                in_fallback += int(fallback_now[0])
                y_ctl = policy.observation(y_ctl, v_e, fallback_now)
        elif isinstance(runtime, RobustCorrector):
            assert contract is not None
            pset = contract.predict_set(y[None])
            v_f = mem.lead_speed(v_e)
            cands = runtime.candidates(pset, y[None], v_e, v_f)
            a_k, d_k = act(cands.observations, v_e, mem, p)
            choice = runtime.decide(cands, cands.observations, to_controls(a_k, d_k), v_e, v_f)
            controls = choice.controls
            y_ctl = choice.y_hat
            fallback += int(choice.safe_action[0])
        else:
            raise ValueError(f"unknown method {method!r} or no runtime for it")
        if contract is not None:
            if pset is None:
                pset = contract.predict_set(y[None])
            covered += int(pset.contains(x[None, 4:7])[0])
        if controls is None:
            v_cap = (
                v_set
                if policy is None
                else float(policy.set_speed(np.array([v_set]), fallback_now)[0])
            )
            accel, delta = act(y_ctl, v_e, mem, p, d_ref, v_cap, time_gap)
        else:
            accel, delta = from_controls(controls)
        if policy is not None:
            runtime.feedback(to_controls(accel, delta))  # type: ignore[union-attr]
        gap_before = x[6]
        mem = update(mem, y_ctl, p)
        known.advance(v_e, mem.lead_speed(v_e), DT)
        crashed, truncated = scene.step(float(accel[0]), float(delta[0]))
        steps += 1
        x = scene.state()
        if isinstance(runtime, RobustCorrector):
            runtime.tracker.advance(to_controls(accel, delta), np.array([x[2]]))
        if gap_before - x[6] > CUT_IN and x[6] < CUT_IN_RANGE:
            cut_ins += 1
            last_cut_in = t
        departed = bool(abs(x[5]) >= HALF_LANE)
        collided = bool(crashed)
        if departed or collided or truncated:
            break
    ep = Episode(
        seed=-1,
        episode=-1,
        method=method,
        fog=weather.fog,
        rain=weather.rain,
        safe=not (departed or collided),
        departed=departed,
        collided=collided,
        distance=scene.travelled(),
        steps=steps,
        covered=covered,
        fallback=fallback,
        fired=fired,
        monitor_fallback=in_fallback,
        cut_ins=cut_ins,
        collided_after_cut_in=collided and (steps - 1 - last_cut_in) * DT <= CUT_IN_WINDOW,
        seconds=time.perf_counter() - t0,
    )
    pairs = {
        "Y": np.asarray(ys).reshape(-1, 3),
        "X": np.asarray(xs).reshape(-1, 3),
        "E": np.tile([weather.fog, weather.rain], (len(ys), 1)),
    }
    return ep, pairs


def to_dataset(chunks: Sequence[dict[str, np.ndarray]]) -> PairDataset:
    """Pairs of several episodes, each its own group."""
    keep = [c for c in chunks if len(c["Y"])]
    groups = np.concatenate([np.full(len(c["Y"]), i) for i, c in enumerate(keep)])
    return PairDataset(
        np.concatenate([c["Y"] for c in keep]),
        np.concatenate([c["X"] for c in keep]),
        np.concatenate([c["E"] for c in keep]),
        Y_NAMES,
        X_NAMES,
        E_NAMES,
        units={"y_theta": "rad", "y_d_L": "m", "y_d_F": "m", "theta": "rad", "d_L": "m"},
        info={"system": HIGHWAY.to_dict()},
        groups=groups,
    )


def collect(env: Any, episodes: int, duration: float) -> PairDataset:
    """Step 1: the data policy's pairs (module docstring)."""
    chunks = []
    for i in range(episodes):
        _, pairs = run_episode(
            env, "perfect", episode_seed("data", 0, i), duration=duration, log=True, excite=True
        )
        chunks.append(pairs)
    return to_dataset(chunks)


def fit(data: PairDataset, seed: int, epochs: int) -> Any:
    """Step 2: CQR on an episode-wise split, per-column inflation, the transform named."""
    parts = split_dataset(data, SPLIT, seed, by="groups")
    # E = (fog, rain) is logged and recorded; CQR's set depends on y alone (the card says so)
    return fit_on_split(
        parts,
        "cqr",
        "default",
        overrides={**CQR, "epochs": epochs},
        transform=TRANSFORM,
        column_scale="per_column",
    )


def deploy(
    env: Any,
    rset: GridInvariantSet,
    per_corrector: int,
    duration: float,
    log: Callable[[str], None],
) -> Callable[[Any, int], PairDataset]:
    """Step 3's deployed loop: each corrector drives ``per_corrector`` episodes."""

    def run(contract: Any, r: int) -> PairDataset:
        rt = correctors(contract, rset)
        chunks = []
        for k, name in enumerate(CORRECTORS):
            safe = 0
            mine = []
            for i in range(per_corrector):
                ep, pairs = run_episode(
                    env,
                    name,
                    episode_seed("round", r, k * per_corrector + i),
                    contract=contract,
                    runtime=rt[name],
                    duration=duration,
                    log=True,
                )
                safe += ep.safe
                mine.append(pairs)
            chunks += mine
            cov = closed_loop_coverage(contract, to_dataset(mine))
            detail.append({"round": r, "corrector": name, "safe": safe, **cov.as_dict()})
            log(f"  round {r}: {name} safe in {safe}/{per_corrector}, coverage {cov.text()}")
        return to_dataset(chunks)

    detail: list[dict[str, Any]] = []
    run.detail = detail  # type: ignore[attr-defined]
    return run


def evaluate(
    env: Any,
    contract: PPCEstimator,
    rset: GridInvariantSet,
    cfg: StudyConfig,
    log: Callable[[str], None],
    methods: Sequence[str] = METHODS,
) -> list[Episode]:
    """Step 4: every method on the same episode seeds."""
    rt = correctors(contract, rset)
    out = []
    for s in range(cfg.seeds):
        for method in methods:
            t0 = time.perf_counter()
            for i in range(cfg.episodes):
                ep, _ = run_episode(
                    env,
                    method,
                    episode_seed("eval", s, i),
                    contract=contract,
                    runtime=rt.get(method),
                    duration=cfg.duration,
                )
                ep.seed, ep.episode = s, i
                out.append(ep)
            mine = [e for e in out if e.seed == s and e.method == method]
            log(
                f"seed {s} {method:12s} safe {sum(e.safe for e in mine)}/{len(mine)} "
                f"({time.perf_counter() - t0:.0f} s)"
            )
    return out


def calibration_diagnostics(data: PairDataset, cfg: StudyConfig) -> dict[str, Any]:
    """What the split and the scaling options measure on the initial data: the same CQR fitted
    on a row-wise and on an episode-wise split; and on the episode-wise one, calibrated with one
    shared inflation and per column."""
    from percorr.contracts import cluster_bootstrap, conformance

    out: dict[str, Any] = {}
    for by in ("rows", "groups"):
        parts = split_dataset(data, SPLIT, cfg.seed, by=by)  # type: ignore[arg-type]
        fitted = fit_on_split(
            parts,
            "cqr",
            "default",
            overrides={**CQR, "epochs": cfg.epochs},
            transform=TRANSFORM,
        )
        test = parts.test
        pset = fitted.estimator.predict_set(test.Y)
        assert test.groups is not None
        ci = cluster_bootstrap(pset.contains(test.X), test.groups)
        rep = fitted.heldout
        out[f"split_{by}"] = {
            "coverage": rep.coverage,
            "ci95": [rep.ci_low, rep.ci_high],
            "ci95_cluster_bootstrap": list(ci),
            "n": rep.n,
            "test_episodes": test.n_groups,
            "per_column": dict(zip(rep.names, rep.per_dim.tolist(), strict=True)),
            "mean_width_bounded": dict(
                zip(rep.names, rep.mean_width_bounded.tolist(), strict=True)
            ),
        }
        if by == "groups":
            est = fitted.estimator
            est.conformalize(
                parts.cal.Y,
                parts.cal.X,
                confidence_level=0.9,
                column_scale="per_column",
                rng=make_rng(7),
            )
            pc = conformance(est.predict_set(test.Y), test.X, transform=est.transform)
            out["per_column_scaling"] = {
                "coverage": pc.coverage,
                "ci95": [pc.ci_low, pc.ci_high],
                "ci95_cluster_bootstrap": list(
                    cluster_bootstrap(est.predict_set(test.Y).contains(test.X), test.groups)
                ),
                "per_column": dict(zip(pc.names, pc.per_dim.tolist(), strict=True)),
                "mean_width_bounded": dict(
                    zip(pc.names, pc.mean_width_bounded.tolist(), strict=True)
                ),
                "column_quantiles": est.column_quantiles.tolist()  # type: ignore[union-attr]
                if est.column_quantiles is not None
                else None,
            }
    return out


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--out", type=Path, default=Path("results/highway"))
    ap.add_argument("--markdown", type=Path, default=None)
    d = StudyConfig()
    for name in (
        "duration",
        "vehicles",
        "data_episodes",
        "round_episodes",
        "rounds",
        "episodes",
        "seeds",
        "epochs",
        "seed",
    ):
        default = getattr(d, name)
        ap.add_argument(f"--{name.replace('_', '-')}", type=type(default), default=default)
    args = ap.parse_args(argv)
    cfg = StudyConfig(**{k: getattr(args, k) for k in asdict(d)})
    command = "python examples/highway/highway_study.py " + " ".join(
        sys.argv[1:] if argv is None else argv
    )
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)

    def log(msg: str) -> None:
        print(msg, flush=True)

    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    rset = compute_invariant_set()
    invariance = check_invariance(rset, 20000, 0)
    timings["R"] = time.perf_counter() - t0
    log(f"R computed; one-step check {invariance}")
    env = make_env(cfg.duration, cfg.vehicles)
    t0 = time.perf_counter()
    data = collect(env, cfg.data_episodes, cfg.duration)
    timings["data"] = time.perf_counter() - t0
    data.to_parquet(out / "D.parquet")
    log(f"data: {len(data)} pairs from {data.n_groups} episodes")
    t0 = time.perf_counter()
    diag = calibration_diagnostics(data, cfg)
    timings["calibration diagnostics"] = time.perf_counter() - t0
    log(f"calibration diagnostics: {json.dumps(diag)}")
    t0 = time.perf_counter()
    deployed = deploy(env, rset, cfg.round_episodes, cfg.duration, log)
    contract, records = on_policy_rounds(
        data,
        lambda ds, r: fit(ds, cfg.seed, cfg.epochs),
        deployed,
        cfg.rounds,
        log=log,
    )
    detail = deployed.detail  # type: ignore[attr-defined]
    timings["on-policy rounds"] = time.perf_counter() - t0
    rounds = [r.as_dict() for r in records]
    (out / "rounds.json").write_text(json.dumps(rounds, indent=2), encoding="utf-8")
    t0 = time.perf_counter()
    episodes = evaluate(env, contract, rset, cfg, log)  # type: ignore[arg-type]
    timings["evaluation"] = time.perf_counter() - t0
    write_episodes(out / "episodes.csv", episodes)
    summary = summarise(episodes, cfg.seeds)
    summary["rounds"] = rounds
    summary["rounds_by_corrector"] = detail
    summary["calibration"] = diag
    summary["invariance"] = invariance
    summary["timings"] = timings
    summary["config"] = asdict(cfg)
    (out / "summary.json").write_text(json.dumps(summary, indent=2), encoding="utf-8")
    text = markdown(summary, rounds, detail, diag, invariance, cfg, timings, command)
    (out / "highway.md").write_text(text, encoding="utf-8")
    if args.markdown is not None:
        args.markdown.write_text(text, encoding="utf-8")
    print(text)


if __name__ == "__main__":
    main()
