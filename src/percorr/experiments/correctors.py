"""The corrected loop with a selectable corrector, optionally behind the conformance monitor.

Choices (``CORRECTORS``):

* ``paper``: the paper's ``C_J`` (its ``J``, samples + the box's riskiest point), unchanged;
* ``value``: the riskiest candidate by a ``J`` read off ``R``
  (:class:`~percorr.contracts.risk_value.ValueCorrector`);
* ``channelwise``: the lateral and the longitudinal riskiest candidates chosen separately (valid
  because ``R`` and the set are products, see :mod:`percorr.contracts.risk_value`);
* ``robust``: no ``x_hat`` at all: a control that keeps every candidate of the set inside ``R``
  for one step (:mod:`percorr.experiments.robust`).

``monitor=True`` passes every set through the temporal-consistency monitor
(:mod:`percorr.experiments.monitor`): sets are intersected with the last step's set moved
through the car's own motion, the monitor fires when they are disjoint, and the controller
then runs in fallback mode (slower, with a wider gap) until the sets agree again.

:func:`run_corrector` evaluates scenarios (default: the 54-scenario grid) and writes, like
:func:`percorr.experiments.experiment.run_observer`, ``evaluate/<label>/results.csv`` and
``traces.npz``, plus ``corrector.csv`` (monitor, false-alarm and safe-action rates per
scenario). :func:`corrector_comparison` builds the side-by-side table of several such runs.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np

from percorr.contracts import RiskFunction, RuntimeCorrector, SampleSet, load_invariant_set
from percorr.contracts.corrector import Contract
from percorr.contracts.grid_invariant import GridInvariantSet
from percorr.contracts.risk_value import ValueCorrector
from percorr.control import BatchController, ControllerMemory, make_batch_controller
from percorr.errors import ConfigError
from percorr.experiments.corrected import CorrectedObserver, Perception
from percorr.experiments.evaluate import (
    ScenarioResult,
    evaluate,
    read_results,
    write_results_csv,
)
from percorr.experiments.lane_filter import PerceptionView, perception_for
from percorr.experiments.monitor import (
    ConsistencyMonitor,
    FallbackPolicy,
    MonitorConfig,
    MonitoredContract,
)
from percorr.experiments.motion import ChassisTracker
from percorr.experiments.robust import RobustConfig, RobustController
from percorr.experiments.runner import EpisodeLog
from percorr.perception import LearnedObserver
from percorr.sim.camera import Frame
from percorr.sim.scenario import Scenario
from percorr.sim.world import World
from percorr.types import (
    D_F,
    D_L,
    P_E,
    P_F,
    STATE_DIM,
    THETA,
    V_E,
    V_F,
    Y_D_F,
    FloatArray,
    observation_from_state,
)

__all__ = [
    "BEST_CORRECTOR",
    "BEST_MONITOR",
    "COMPARISON_COLUMNS",
    "CORRECTORS",
    "DEVELOPMENT_WEATHERS",
    "CorrectedLoop",
    "corrector_comparison",
    "corrector_label",
    "development_grid",
    "ensure_reference_runs",
    "make_corrected_loop",
    "monitor_rows",
    "run_corrector",
    "write_comparison",
    "write_csv",
]

CORRECTORS = ("paper", "value", "channelwise", "robust")
# The new configuration that recovered most on the development grid (contract weathers, not
# W1-W6; tied with the plain paper corrector, see the README), timed by the bench group beside
# the plain paper corrector: paper behind the monitor.
BEST_CORRECTOR = "paper"
BEST_MONITOR = True
# The development grid: the harshest contract weathers (fog >= 50 or night with rain), where h
# errs as in the test weathers, plus one clear one. Design choices are compared here, on weathers
# of D, never on W1-W6.
DEVELOPMENT_WEATHERS = ("CW06", "CW12", "CW15", "CW18", "CW19", "CW20", "CW01")
_SET_COLS = (THETA, D_L, D_F)


def development_grid(weathers: Sequence[str] = DEVELOPMENT_WEATHERS) -> list[Scenario]:
    """The grid's scenarios (tracks x controllers, the grid's lead) in contract weathers; seeds
    differ from the test grid's."""
    from percorr.experiments.grid import GRID_CONTROLLERS, GRID_TRACKS, grid_scenario

    combos = [(t, w, c) for t in GRID_TRACKS for w in weathers for c in GRID_CONTROLLERS]
    return [grid_scenario(t, w, c, seed=1000 + i) for i, (t, w, c) in enumerate(combos)]


def corrector_label(choice: str, monitor: bool = False, contract: str | None = None) -> str:
    """Folder name under ``evaluate/``: ``corrected-<choice>[-monitor][-<contract stem>]``
    (no contract suffix for the shipped default)."""
    label = f"corrected-{choice}" + ("-monitor" if monitor else "")
    if contract not in (None, "default"):
        label += f"-{Path(str(contract)).stem}"
    return label


# ---------------------------------------------------------------------------------------------
# observers
# ---------------------------------------------------------------------------------------------
@dataclass
class _MonitoredObserver(CorrectedObserver):
    """:class:`CorrectedObserver` whose corrector reads sets through the monitor."""

    monitor: ConsistencyMonitor | None = None
    raw: Contract | None = None
    _raw_set: SampleSet | None = field(default=None, init=False)

    def reset(self, batch: int) -> None:
        super().reset(batch)
        if self.monitor is not None:
            self.monitor.reset(batch)

    def observe(self, world: World, need_frame: bool) -> tuple[FloatArray, Frame | None]:
        assert self.monitor is not None
        self.monitor.begin_step(world.ego_speed)
        y, frame = super().observe(world, need_frame)
        self._record.update(_monitor_record(self.monitor, self._raw_box()))
        return y, frame

    def _raw_box(self) -> tuple[FloatArray, FloatArray]:
        contract = cast(MonitoredContract, self.corrector.contract)
        pset = contract.last_raw
        return _full_box(pset)

    def after_control(self, u: FloatArray, memory: ControllerMemory, dt: float) -> None:
        super().after_control(u, memory, dt)
        assert self.monitor is not None
        self.monitor.end_step(u)


def _full_box(pset: SampleSet | None) -> tuple[FloatArray, FloatArray]:
    if pset is None:
        return np.zeros((0, STATE_DIM)), np.zeros((0, STATE_DIM))
    b = len(pset)
    lo = np.full((b, STATE_DIM), -np.inf)
    hi = np.full((b, STATE_DIM), np.inf)
    lo[:, list(_SET_COLS)] = pset.lower
    hi[:, list(_SET_COLS)] = pset.upper
    return lo, hi


def _monitor_record(
    monitor: ConsistencyMonitor, raw: tuple[FloatArray, FloatArray]
) -> dict[str, FloatArray]:
    return {
        "monitor_fired": monitor.fired.astype(np.float64),
        "monitor_fired_lateral": monitor.fired_lateral.astype(np.float64),
        "monitor_fired_gap": monitor.fired_gap.astype(np.float64),
        "monitor_fallback": monitor.fallback.astype(np.float64),
        "raw_lower": raw[0],
        "raw_upper": raw[1],
    }


@dataclass
class _RobustObserver(PerceptionView):
    """h, then the set ``M^-1(y)`` (through the monitor if any) handed to the robust controller;
    ``y`` passes to the controller unchanged (the controller does the correcting)."""

    perception: Perception
    contract: Contract
    robust: RobustController
    tracker: ChassisTracker
    monitor: ConsistencyMonitor | None = None
    name: str = "corrected"
    _odometry: FloatArray = field(default_factory=lambda: np.zeros(0), init=False)
    _lead_speed: FloatArray | None = field(default=None, init=False)
    _record: dict[str, FloatArray] = field(default_factory=dict, init=False)
    _paper: RuntimeCorrector | None = field(default=None, init=False)
    _v_e: FloatArray = field(default_factory=lambda: np.zeros(0), init=False)

    def reset(self, batch: int) -> None:
        self.perception.reset(batch)
        self._odometry = np.zeros(batch)
        self._lead_speed = None
        self._record = {}
        self.tracker.state = np.zeros((0, 6))
        if self.monitor is not None:
            self.monitor.reset(batch)

    def observe(self, world: World, need_frame: bool) -> tuple[FloatArray, Frame | None]:
        y, frame = self.perception.observe(world, need_frame)
        b = y.shape[0]
        if self._odometry.shape[0] != b:
            self.reset(b)
        v_e = world.ego_speed
        self._v_e = v_e
        if self.monitor is not None:
            self.monitor.begin_step(v_e)
        if self.tracker.batch != b:
            self.tracker.reset(v_e)
        lead = v_e if self._lead_speed is None else self._lead_speed
        pset = self.contract.predict_set(self.contract_input(y))
        nominal = None
        if self.robust.config.nominal in ("paper", "paper_lateral"):
            nominal = self._paper_observation(pset, y, v_e, lead)
        self.robust.prepare(pset, lead, nominal)
        self.robust.fallback_rows = None if self.monitor is None else self.monitor.fallback.copy()
        lo, hi = _full_box(pset)
        self._record = {"y_h": y, "set_lower": lo, "set_upper": hi}
        if self.monitor is not None:
            raw = cast(MonitoredContract, self.contract).last_raw
            self._record.update(_monitor_record(self.monitor, _full_box(raw)))
        return y, frame

    def _paper_observation(
        self, pset: SampleSet, y: FloatArray, v_e: FloatArray, lead: FloatArray
    ) -> FloatArray:
        """``h*(C_J(set))`` with the paper's J, from this step's set (no second prediction)."""
        if self._paper is None:
            self._paper = RuntimeCorrector(self.contract, self.robust.invariant_set)
        ctx = np.zeros((y.shape[0], STATE_DIM))
        ctx[:, P_E], ctx[:, V_E], ctx[:, V_F] = self._odometry, v_e, lead
        ctx[:, D_F] = y[:, Y_D_F]
        ctx[:, P_F] = ctx[:, P_E] + ctx[:, D_F]
        res = self._paper.choose(pset, ctx)
        return np.asarray(observation_from_state(res.x_hat))

    def after_control(self, u: FloatArray, memory: ControllerMemory, dt: float) -> None:
        self.forward_control(u, memory, dt)
        self._lead_speed = np.asarray(memory.lead_speed, dtype=np.float64).copy()
        y_hat = self.robust.y_hat
        x_hat = np.zeros((y_hat.shape[0], STATE_DIM))
        x_hat[:, THETA], x_hat[:, D_L], x_hat[:, D_F] = y_hat[:, 0], y_hat[:, 1], y_hat[:, Y_D_F]
        x_hat[:, P_E] = self._odometry
        x_hat[:, P_F] = self._odometry + y_hat[:, Y_D_F]
        x_hat[:, V_F] = self._lead_speed
        self._record.update(
            {
                "y_hat": y_hat,
                "x_hat": x_hat,
                "fallback": self.robust.safe_action.astype(np.float64),
                "safe_lateral": self.robust.safe_lateral.astype(np.float64),
                "safe_gap": self.robust.safe_gap.astype(np.float64),
            }
        )
        if self.monitor is not None:
            self.monitor.end_step(u)
        else:
            self.tracker.advance(u)
        self._odometry = self._odometry + self._v_e * dt

    def step_record(self) -> dict[str, FloatArray]:
        return dict(self._record)


@dataclass
class _FallbackController:
    """A controller that applies the fallback policy on the rows the monitor flags."""

    base: BatchController
    monitor: ConsistencyMonitor
    policy: FallbackPolicy

    @property
    def names(self) -> tuple[str, ...]:
        return self.base.names

    def init_memory(
        self, batch: int, set_speed: float | FloatArray | None = None
    ) -> ControllerMemory:
        return self.base.init_memory(batch, set_speed)

    def act(
        self, y: FloatArray, v_e: FloatArray, memory: ControllerMemory, dt: float
    ) -> tuple[FloatArray, ControllerMemory]:
        rows = self.monitor.fallback
        u, new = self.base.act(
            self.policy.observation(y, v_e, rows), v_e, self.policy.memory(memory, rows), dt
        )
        return u, dataclasses.replace(new, set_speed=memory.set_speed)


# ---------------------------------------------------------------------------------------------
# assembly
# ---------------------------------------------------------------------------------------------
@dataclass
class CorrectedLoop:
    """An observer and a controller factory that belong together (the runner takes both)."""

    observer: Any
    make_controller: Callable[[Sequence[Scenario]], Any]
    choice: str
    monitor: ConsistencyMonitor | None


def make_corrected_loop(
    choice: str,
    contract: Contract,
    *,
    perception: Perception | None = None,
    invariant_set: GridInvariantSet | None = None,
    monitor: bool | MonitorConfig = False,
    robust: RobustConfig = RobustConfig(),
) -> CorrectedLoop:
    """The loop for one corrector choice (module docstring). ``paper`` without monitor is
    exactly the observer ``make_observer("corrected")`` builds."""
    if choice not in CORRECTORS:
        raise ConfigError(f"unknown corrector {choice!r}; known: {', '.join(CORRECTORS)}")
    if perception is None:
        from percorr.perception import load_perception

        perception = LearnedObserver(load_perception())
    perception = perception_for(perception, getattr(contract, "y_names", ()))
    inv = invariant_set if invariant_set is not None else load_invariant_set()
    tracker = ChassisTracker()
    mon: ConsistencyMonitor | None = None
    used: Contract = contract
    if monitor:
        cfg = monitor if isinstance(monitor, MonitorConfig) else MonitorConfig()
        mon = ConsistencyMonitor(cfg, tracker)
        used = MonitoredContract(contract, mon)

    def base_controller(scenarios: Sequence[Scenario]) -> BatchController:
        return make_batch_controller([s.controller for s in scenarios])

    if choice == "robust":
        obs = _RobustObserver(perception, used, cast(RobustController, None), tracker, mon)

        def make_robust(scenarios: Sequence[Scenario]) -> RobustController:
            ctrl = RobustController(base_controller(scenarios), inv, tracker, robust)
            if mon is not None:
                ctrl.policy = FallbackPolicy(mon.config)
            obs.robust = ctrl
            return ctrl

        return CorrectedLoop(obs, make_robust, choice, mon)
    if choice == "paper":
        corrector: Any = RuntimeCorrector(used, inv, RiskFunction.paper())
    else:
        corrector = ValueCorrector(used, inv, cast(Any, choice))
    if mon is None:
        return CorrectedLoop(
            CorrectedObserver(perception, cast(RuntimeCorrector, corrector)),
            base_controller,
            choice,
            None,
        )
    m = mon
    observer = _MonitoredObserver(perception, cast(RuntimeCorrector, corrector), monitor=m)

    def make_fallback(scenarios: Sequence[Scenario]) -> _FallbackController:
        return _FallbackController(base_controller(scenarios), m, FallbackPolicy(m.config))

    return CorrectedLoop(observer, make_fallback, choice, mon)


# ---------------------------------------------------------------------------------------------
# runs and reports
# ---------------------------------------------------------------------------------------------
MONITOR_COLUMNS = (
    "scenario",
    "weather",
    "corrector",
    "monitor",
    "steps",
    "monitor_rate",
    "monitor_lateral_rate",
    "monitor_gap_rate",
    "false_alarm_rate",
    "fallback_mode_rate",
    "safe_action_rate",
    "raw_set_coverage",
)


def monitor_rows(
    scenarios: Sequence[Scenario], log: EpisodeLog, choice: str, monitor: bool
) -> list[dict[str, Any]]:
    """Per-scenario monitor and safe-action rates from a corrected run's log.

    ``false_alarm_rate``: share of steps where the monitor fired although the true state lay in
    the new (unfiltered) set. ``raw_set_coverage``: share of steps whose true state lay in the
    new set.
    """
    ex = log.extras
    out = []
    for i, sc in enumerate(scenarios):
        run = log.running[:, i]
        n = int(run.sum())
        row: dict[str, Any] = {
            "scenario": sc.name,
            "weather": sc.weather,
            "corrector": choice,
            "monitor": monitor,
            "steps": n,
        }
        nan = float("nan")

        def rate(key: str, *, _run: np.ndarray = run, _i: int = i, _n: int = n) -> float:
            return float(ex[key][_run, _i].mean()) if key in ex and _n else float("nan")

        x = log.x[:-1][run, i]
        if "raw_lower" in ex and n:
            lo, hi = ex["raw_lower"][run, i], ex["raw_upper"][run, i]
            inside = np.all((x >= lo) & (x <= hi), axis=1)
            fired = ex["monitor_fired"][run, i] > 0.5
            row["false_alarm_rate"] = float((fired & inside).mean())
            row["raw_set_coverage"] = float(inside.mean())
        else:
            row["false_alarm_rate"] = nan
            row["raw_set_coverage"] = nan
        row["monitor_rate"] = rate("monitor_fired")
        row["monitor_lateral_rate"] = rate("monitor_fired_lateral")
        row["monitor_gap_rate"] = rate("monitor_fired_gap")
        row["fallback_mode_rate"] = rate("monitor_fallback")
        row["safe_action_rate"] = rate("fallback") if "safe_lateral" in ex else nan
        out.append(row)
    return out


def write_csv(rows: Sequence[Mapping[str, Any]], columns: Sequence[str], path: Path) -> Path:
    """Rows of plain values as CSV (floats with 4 decimals)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=list(columns))
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.4f}" if isinstance(v, float) else v) for k, v in r.items()})
    return path


def run_corrector(
    choice: str,
    out: Path,
    seed: int = 0,
    contract: str | None = None,
    monitor: bool | MonitorConfig = False,
    scenarios: Sequence[Scenario] | None = None,
    progress: bool = True,
    robust: RobustConfig = RobustConfig(),
    label: str | None = None,
) -> tuple[list[ScenarioResult], Path]:
    """Evaluate ``scenarios`` (default: the 54-scenario grid) with one corrector choice.

    Writes ``out/evaluate/<label>/results.csv``, ``traces.npz`` and ``corrector.csv``
    (``label`` defaults to :func:`corrector_label`); returns the rows and the path of
    ``results.csv``. ``contract`` is a ``.pt`` file or a shipped name (default: ``default``).
    """
    from percorr.experiments.grid import scenario_grid
    from percorr.experiments.observers import DEFAULT_CONTRACT, load_contract_spec
    from percorr.experiments.progress import Progress
    from percorr.experiments.traces import save_trace

    chosen = list(scenarios) if scenarios is not None else scenario_grid()
    spec = contract or DEFAULT_CONTRACT
    ppc = cast(Contract, load_contract_spec(spec))
    loop = make_corrected_loop(choice, ppc, monitor=monitor, robust=robust)
    label = label or corrector_label(choice, bool(monitor), spec)
    loop.observer.name = label
    total = int(max(s.timeout for s in chosen) / 0.05)
    with Progress(total, f"evaluate [{label}] {len(chosen)} scenarios", enabled=progress) as bar:
        rows, log = evaluate(
            chosen,
            loop.observer,
            loop.make_controller,
            seed=seed,
            on_step=lambda i, n: bar.update(i, f"{n} running"),
        )
    folder = out / "evaluate" / label
    path = write_results_csv(rows, folder / "results.csv")
    save_trace(log, [s.name for s in chosen], folder / "traces.npz")
    write_csv(
        monitor_rows(chosen, log, choice, bool(monitor)), MONITOR_COLUMNS, folder / "corrector.csv"
    )
    return rows, path


def ensure_reference_runs(
    out: Path, scenarios: Sequence[Scenario], seed: int = 0, progress: bool = True
) -> None:
    """Run ``perfect`` and ``learned`` on ``scenarios`` into ``out/evaluate/`` unless results for
    exactly these scenarios are there already (the comparison needs both)."""
    from percorr.experiments.evaluate import evaluate_batch
    from percorr.experiments.observers import make_observer

    names = [s.name for s in scenarios]
    for obs in ("perfect", "learned"):
        path = out / "evaluate" / obs / "results.csv"
        if path.is_file() and [r.scenario for r in read_results(path)] == names:
            continue
        rows = evaluate_batch(scenarios, make_observer(obs), seed=seed, progress=progress)
        write_results_csv(rows, path)


COMPARISON_COLUMNS = (
    "corrector",
    "scenarios",
    "unsafe_with_h",
    "recovered",
    "regressions",
    "safe_corrected",
    "mean_time_increase_pct",
    "w6_time_increase_pct",
    "fallback_rate",
    "monitor_rate",
    "false_alarm_rate",
    "safe_action_rate",
)


def _mean(values: Sequence[float]) -> float:
    vals = [v for v in values if not math.isnan(v)]
    return float(sum(vals) / len(vals)) if vals else math.nan


def corrector_comparison(out: Path, labels: Sequence[str]) -> list[dict[str, Any]]:
    """One row per corrected run ``evaluate/<label>`` against ``evaluate/perfect`` and
    ``evaluate/learned``: recovered, regressions, time increases, fallback/monitor rates.

    ``w6_time_increase_pct`` is the mean over the clear-weather (W6) scenarios of the corrected
    time to finish over h*'s (NaN if one of them did not finish).
    """
    from percorr.experiments.tables import compare, summary

    ev = out / "evaluate"
    perfect = read_results(ev / "perfect" / "results.csv")
    learned = read_results(ev / "learned" / "results.csv")
    table = []
    for label in labels:
        rows = compare(perfect, learned, read_results(ev / label / "results.csv"))
        s = summary(rows)
        w6 = [c.time_increase_pct for c in rows if c.perfect.weather == "W6"]
        extra_path = ev / label / "corrector.csv"
        extra = (
            list(csv.DictReader(extra_path.open(encoding="utf-8"))) if extra_path.is_file() else []
        )

        def col(key: str, _extra: list[dict[str, str]] = extra) -> float:
            vals = [float(r[key]) for r in _extra if r.get(key) not in (None, "", "nan")]
            return _mean(vals)

        table.append(
            {
                "corrector": label,
                "scenarios": s["scenarios"],
                "unsafe_with_h": s["unsafe_with_h"],
                "recovered": s["recovered"],
                "regressions": s["regressions"],
                "safe_corrected": s["safe_corrected"],
                "mean_time_increase_pct": s["mean_time_increase_pct"],
                "w6_time_increase_pct": _mean(w6)
                if all(not math.isnan(v) for v in w6)
                else math.nan,
                "fallback_rate": s["mean_fallback_rate_corrected"],
                "monitor_rate": col("monitor_rate"),
                "false_alarm_rate": col("false_alarm_rate"),
                "safe_action_rate": col("safe_action_rate"),
            }
        )
    return table


def write_comparison(table: Sequence[Mapping[str, Any]], stem: Path) -> tuple[Path, Path]:
    """``stem.csv`` and ``stem.md`` of :func:`corrector_comparison`'s rows."""
    from percorr.experiments.tables import markdown

    path_csv = write_csv(table, COMPARISON_COLUMNS, stem.with_suffix(".csv"))

    def fmt(v: Any) -> str:
        if isinstance(v, float):
            return "–" if math.isnan(v) else f"{v:.3g}" if abs(v) < 1 else f"{v:.2f}"
        return str(v)

    body = [[fmt(r[c]) for c in COMPARISON_COLUMNS] for r in table]
    md = stem.with_suffix(".md")
    md.write_text(markdown(list(COMPARISON_COLUMNS), body), encoding="utf-8")
    return md, path_csv
