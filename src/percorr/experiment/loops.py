"""The corrected loop with a selectable corrector, optionally behind the conformance monitor:
the observer and the controller the runner drives, assembled per choice.

Choices (``CORRECTORS``):

* ``paper``: the paper's ``C_J`` (its ``J``, samples + the box's riskiest point), unchanged;
* ``value``: the riskiest candidate by a ``J`` read off ``R``
  (:class:`~percorr.runtime.value.ValueCorrector`);
* ``channelwise``: the lateral and the longitudinal riskiest candidates chosen separately (valid
  because ``R`` and the set are products, see :mod:`percorr.runtime.value`);
* ``robust``: no ``x_hat`` at all: a control that keeps every candidate of the set inside ``R``
  for one step (:mod:`percorr.runtime.robust`).

``monitor=True`` passes every set through the temporal-consistency monitor
(:mod:`percorr.runtime.monitor`): sets are intersected with the last step's set moved through the
car's own motion, the monitor fires when they are disjoint, and the controller then runs in
fallback mode (slower, with a wider gap) until the sets agree again.

The observer and the controller of one loop share one :class:`RobustStep` (robust) or the
monitor (fallback mode): the observer writes what it saw, the controller reads it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np

from percorr.contracts.sets import Contract, SampleSet
from percorr.control import BatchController, ControllerMemory, make_batch_controller, select_memory
from percorr.errors import ConfigError
from percorr.experiment.corrected import (
    CorrectedObserver,
    Perception,
    full_box,
    monitor_record,
)
from percorr.experiment.perceived import PerceptionView, perception_for
from percorr.perception import LearnedObserver
from percorr.runtime.adaptive import AdaptiveConfig, AdaptiveContract
from percorr.runtime.corrector import RuntimeCorrector
from percorr.runtime.invariant import GridInvariantSet, load_invariant_set
from percorr.runtime.monitor import (
    ConsistencyMonitor,
    FallbackPolicy,
    MonitorConfig,
    MonitoredContract,
)
from percorr.runtime.motion import ChassisTracker
from percorr.runtime.pipeline import AccContext
from percorr.runtime.risk import RiskFunction
from percorr.runtime.robust import RobustCandidates, RobustChoice, RobustConfig, RobustCorrector
from percorr.runtime.value import ValueCorrector
from percorr.sim.camera import Frame
from percorr.sim.scenario import Scenario
from percorr.sim.vehicle import Chassis
from percorr.sim.world import World, WorldView
from percorr.types import (
    D_F,
    D_L,
    P_E,
    P_F,
    STATE_DIM,
    THETA,
    V_F,
    Y_D_F,
    BoolArray,
    FloatArray,
    IntArray,
    observation_from_state,
)

__all__ = [
    "CORRECTORS",
    "CorrectedLoop",
    "RobustController",
    "RobustObserver",
    "RobustStep",
    "make_corrected_loop",
]

CORRECTORS = ("paper", "value", "channelwise", "robust")


# ---------------------------------------------------------------------------------------------
# robust: an observer that prepares the candidates, a controller that decides
# ---------------------------------------------------------------------------------------------
@dataclass
class RobustStep:
    """What the robust observer and controller of one loop pass each other every step."""

    candidates: RobustCandidates | None = None
    lead_speed: FloatArray | None = None
    fallback_rows: BoolArray | None = None  # the monitor's fallback mode, if there is one
    choice: RobustChoice | None = None


@dataclass
class RobustObserver(PerceptionView):
    """h, then the set ``M^-1(y)`` (through the monitor if any) and the robust corrector's
    candidate observations, left in :attr:`shared` for the :class:`RobustController`; ``y``
    passes to the controller unchanged (the controller does the correcting)."""

    perception: Perception
    contract: Contract
    corrector: RobustCorrector
    shared: RobustStep
    monitor: ConsistencyMonitor | None = None
    name: str = "corrected"
    known: AccContext = field(default_factory=AccContext, init=False)
    _record: dict[str, FloatArray] = field(default_factory=dict, init=False)
    _paper: RuntimeCorrector | None = field(default=None, init=False)
    _v_e: FloatArray = field(default_factory=lambda: np.zeros(0), init=False)

    @property
    def tracker(self) -> ChassisTracker:
        return self.corrector.tracker

    def reset(self, batch: int) -> None:
        self.perception.reset(batch)
        self.known.reset(batch)
        self._record = {}
        self.tracker.state = np.zeros((0, 6))
        if self.monitor is not None:
            self.monitor.reset(batch)

    def select(self, rows: IntArray) -> None:
        """Keep the scenes ``rows`` (in that order); the others leave the batch."""
        self.perception.select(rows)
        self.known.select(rows)
        if self.monitor is not None:
            self.monitor.select(rows)  # and its tracker, the corrector's
        else:
            self.tracker.select(rows)
        self._v_e = self._v_e[rows] if self._v_e.shape[0] else self._v_e
        self._record = {}
        self.shared.candidates = self.shared.choice = None
        self.shared.lead_speed = self.shared.fallback_rows = None

    def observe(
        self, world: World | WorldView, need_frame: bool
    ) -> tuple[FloatArray, Frame | None]:
        y, frame = self.perception.observe(world, need_frame)
        b = y.shape[0]
        if self.known.batch != b:
            self.reset(b)
        v_e = world.ego_speed
        self._v_e = v_e
        if self.monitor is not None:
            self.monitor.begin_step(v_e)
        if self.tracker.batch != b:
            self.tracker.reset(v_e)
        lead = v_e if self.known.lead_speed is None else self.known.lead_speed
        pset = self.contract.predict_set(
            self.contract_input(y, getattr(self.contract, "y_names", ()))
        )
        nominal = None
        if self.corrector.config.nominal in ("paper", "paper_lateral"):
            nominal = self._paper_observation(pset, y, v_e)
        self.shared.candidates = self.corrector.candidates(pset, y, v_e, lead, nominal)
        self.shared.lead_speed = np.asarray(lead, dtype=np.float64)
        self.shared.fallback_rows = None if self.monitor is None else self.monitor.fallback.copy()
        self.shared.choice = None
        lo, hi = full_box(pset)
        self._record = {"y_h": y, "set_lower": lo, "set_upper": hi}
        if self.monitor is not None:
            raw = cast(MonitoredContract, self.contract).last_raw
            self._record.update(monitor_record(self.monitor, full_box(raw)))
        return y, frame

    def _paper_observation(self, pset: SampleSet, y: FloatArray, v_e: FloatArray) -> FloatArray:
        """``h*(C_J(set))`` with the paper's J, from this step's set (no second prediction)."""
        if self._paper is None:
            self._paper = RuntimeCorrector(self.contract, self.corrector.invariant_set)
        res = self._paper.choose(pset, self.known.context(y, v_e))
        return np.asarray(observation_from_state(res.x_hat))

    def after_control(self, u: FloatArray, memory: ControllerMemory, dt: float) -> None:
        self.forward_control(u, memory, dt)
        choice = self.shared.choice
        if choice is None:
            raise ConfigError("the robust observer's controller did not act on this step")
        lead_speed = np.asarray(memory.lead_speed, dtype=np.float64).copy()
        y_hat = choice.y_hat
        x_hat = np.zeros((y_hat.shape[0], STATE_DIM))
        x_hat[:, THETA], x_hat[:, D_L], x_hat[:, D_F] = y_hat[:, 0], y_hat[:, 1], y_hat[:, Y_D_F]
        x_hat[:, P_E] = self.known.odometry
        x_hat[:, P_F] = self.known.odometry + y_hat[:, Y_D_F]
        x_hat[:, V_F] = lead_speed
        self._record.update(
            {
                "y_hat": y_hat,
                "x_hat": x_hat,
                "fallback": choice.safe_action.astype(np.float64),
                "safe_lateral": choice.safe_lateral.astype(np.float64),
                "safe_gap": choice.safe_gap.astype(np.float64),
            }
        )
        if self.monitor is not None:
            self.monitor.end_step(u)
        else:
            self.tracker.advance(u)
        self.known.advance(self._v_e, lead_speed, dt)

    def step_record(self) -> dict[str, FloatArray]:
        return dict(self._record)


class RobustController:
    """The scenes' controllers (C1-C3 by row) asked about every candidate of the
    :class:`RobustObserver`'s step, and the robust corrector's decision applied.

    Args:
        base: the scenes' controllers.
        corrector: the robust corrector (the observer's).
        shared: the step the observer prepared (the observer's).
        policy: the monitor's fallback policy (a lower set speed, a wider gap on its fallback
            rows), or ``None`` without a monitor.
    """

    def __init__(
        self,
        base: BatchController,
        corrector: RobustCorrector,
        shared: RobustStep,
        policy: FallbackPolicy | None = None,
    ) -> None:
        self.base = base
        self.corrector = corrector
        self.shared = shared
        self.policy = policy
        self._tiled = make_batch_controller(list(base.names) * corrector.n_candidates)
        self._max_steer = float(next(iter(base.controllers.values())).params.max_steer)  # type: ignore[attr-defined]

    @property
    def names(self) -> tuple[str, ...]:
        return self.base.names

    def select(self, rows: IntArray) -> RobustController:
        """The controller of the scenes ``rows`` (in that order)."""
        return RobustController(self.base.select(rows), self.corrector, self.shared, self.policy)

    def init_memory(
        self, batch: int, set_speed: float | FloatArray | None = None
    ) -> ControllerMemory:
        return self.base.init_memory(batch, set_speed)

    def act(
        self, y: FloatArray, v_e: FloatArray, memory: ControllerMemory, dt: float
    ) -> tuple[FloatArray, ControllerMemory]:
        """Controls ``(B, 3)`` and the new memory (the nominal call's, steering as applied)."""
        cands, v_f = self.shared.candidates, self.shared.lead_speed
        if cands is None or v_f is None:
            raise ConfigError("the robust observer must observe before the controller acts")
        v_e = np.asarray(v_e, dtype=np.float64)
        k = self.corrector.n_candidates
        b = cands.observations.shape[1]
        obs = cands.observations
        mem = memory
        rows_fb = self.shared.fallback_rows
        if self.policy is not None and rows_fb is not None:
            mem = self.policy.memory(memory, rows_fb)
            obs = self.policy.observation(obs, v_e[None, :], rows_fb[None, :])
        rows = np.tile(np.arange(b), k)
        u_all, mem_all = self._tiled.act(
            obs.reshape(k * b, 3), np.tile(v_e, k), select_memory(mem, rows), dt
        )
        choice = self.corrector.decide(cands, obs, u_all.reshape(k, b, 3), v_e, v_f)
        self.shared.choice = choice
        # the nominal call's memory, with the steering actually applied
        g2 = self.corrector.nominal_index
        new_mem = select_memory(mem_all, np.arange(g2 * b, (g2 + 1) * b))
        new_mem = dataclasses.replace(
            new_mem,
            prev_delta=-choice.controls[:, 2] * self._max_steer,
            set_speed=memory.set_speed,
        )
        return choice.controls, new_mem


# ---------------------------------------------------------------------------------------------
# the fallback mode of the monitored observation correctors
# ---------------------------------------------------------------------------------------------
@dataclass
class FallbackController:
    """A controller that applies the monitor's fallback policy on the rows it flags."""

    base: BatchController
    monitor: ConsistencyMonitor
    policy: FallbackPolicy

    @property
    def names(self) -> tuple[str, ...]:
        return self.base.names

    def select(self, rows: IntArray) -> FallbackController:
        """The controller of the scenes ``rows`` (in that order)."""
        return FallbackController(self.base.select(rows), self.monitor, self.policy)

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


def _base_controller(scenarios: Sequence[Scenario]) -> BatchController:
    return make_batch_controller([s.controller for s in scenarios])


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
    tracker = ChassisTracker(Chassis())
    mon: ConsistencyMonitor | None = None
    if monitor:
        cfg = monitor if isinstance(monitor, MonitorConfig) else MonitorConfig()
        domain = getattr(contract, "input_domain", None) if cfg.domain else None
        mon = ConsistencyMonitor(cfg, tracker, domain=domain)
        if cfg.adapt > 0.0:
            if choice == "robust":
                raise ConfigError("the adaptive inflation (adapt > 0) runs with paper or value")
            contract = AdaptiveContract(
                contract, AdaptiveConfig(gamma=cfg.adapt, target=cfg.adapt_target), mon
            )
    if choice == "robust":
        corrector = RobustCorrector(inv, tracker, robust)
        shared = RobustStep()
        used = contract if mon is None else MonitoredContract(contract, mon)
        obs = RobustObserver(perception, used, corrector, shared, mon)
        policy = None if mon is None else FallbackPolicy(mon.config)

        def make_robust(scenarios: Sequence[Scenario]) -> RobustController:
            return RobustController(_base_controller(scenarios), corrector, shared, policy)

        return CorrectedLoop(obs, make_robust, choice, mon)
    if choice == "paper":
        chooser: RuntimeCorrector | ValueCorrector = RuntimeCorrector(
            contract, inv, RiskFunction.paper()
        )
    else:
        chooser = ValueCorrector(contract, inv, cast(Any, choice))
    observer = CorrectedObserver(perception, chooser, monitor=mon)
    if mon is None:
        return CorrectedLoop(observer, _base_controller, choice, None)
    m = mon

    def make_fallback(scenarios: Sequence[Scenario]) -> FallbackController:
        return FallbackController(_base_controller(scenarios), m, FallbackPolicy(m.config))

    return CorrectedLoop(observer, make_fallback, choice, mon)
