"""The corrected observer: learned perception ``h`` followed by ``(M^-1, C_J, h*)``.

Each step, for the whole batch at once (the paper's corrected loop)::

    y      = h(frame)                         # camera RGB + depth only
    set    = M^-1(y)                          # one predict_set call for the B observations
    x_hat  = C_J(set ∩ R)                     # the riskiest candidate inside the invariant set
    y_hat  = h*(x_hat)                        # what the controller receives

The contract covers some state columns (by default ``theta, d_L, d_F``); the other columns of a
candidate come from what the car itself knows, never from the true state:

* ``v_E``: odometry (the world's ``ego_speed``);
* ``v_F``: the controller's own lead-speed estimate after its previous step (its memory); the ego
  speed before the first step, as the controller assumes when no lead is tracked;
* ``p_E``: odometry distance integrated from ``v_E`` since the episode began, ``p_F = p_E + d_F``.
  Neither station is read by ``R`` or by the paper's ``J``.

The observer touches the world only through ``render()``, ``ego_speed``, ``camera`` and
``batch`` (a test runs it against a world whose other attributes raise). What it records each
step (:meth:`CorrectedObserver.step_record`) feeds the evaluation's diagnostics: the raw ``y``,
``y_hat``, the set's box and whether ``C_J`` fell back.

With a ``monitor`` (:class:`~percorr.runtime.monitor.ConsistencyMonitor`) the sets pass
through it before ``C_J`` (the runtime's :class:`~percorr.runtime.pipeline.CorrectionPipeline`
does the predicting, monitoring and choosing), and the step record gains the monitor's flags and
the contract's own set before it (``raw_lower``, ``raw_upper``).

Optionally (``environment``, off by default) it also infers the weather from h's last
observations (:class:`~percorr.contracts.environment.EnvironmentMonitor`) and adds the estimate
to the step record (``env_mean``, ``env_lower``, ``env_upper``, ``env_outside``,
``env_hull_distance``). The estimate is only recorded: ``y_hat`` and everything the controller
receives are the same with or without it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from percorr.contracts.sets import SampleSet
from percorr.control import ControllerMemory
from percorr.experiment.perceived import FilteredObserver, PerceptionView
from percorr.perception import LearnedObserver
from percorr.runtime.corrector import RuntimeCorrector
from percorr.runtime.environment import EnvironmentMonitor
from percorr.runtime.monitor import ConsistencyMonitor
from percorr.runtime.pipeline import AccContext, CorrectionPipeline, PipelineStep
from percorr.runtime.value import ValueCorrector
from percorr.sim.camera import Frame
from percorr.sim.world import World, WorldView
from percorr.types import D_F, D_L, STATE_DIM, STATE_NAMES, THETA, V_E, FloatArray, IntArray

__all__ = ["SET_COLUMNS", "CorrectedObserver", "Perception", "full_box", "monitor_record"]

Perception = LearnedObserver | FilteredObserver  # h, or h followed by the lane filter
SET_COLUMNS = (THETA, D_L, D_F)  # the state columns of the ACC contracts' sets


def full_box(pset: SampleSet | None) -> tuple[FloatArray, FloatArray]:
    """``(B, 7)`` corners of a set over ``theta, d_L, d_F`` in the full state (other columns
    unbounded)."""
    if pset is None:
        return np.zeros((0, STATE_DIM)), np.zeros((0, STATE_DIM))
    b = len(pset)
    lo = np.full((b, STATE_DIM), -np.inf)
    hi = np.full((b, STATE_DIM), np.inf)
    lo[:, list(SET_COLUMNS)] = pset.lower
    hi[:, list(SET_COLUMNS)] = pset.upper
    return lo, hi


def monitor_record(
    monitor: ConsistencyMonitor, raw: tuple[FloatArray, FloatArray]
) -> dict[str, FloatArray]:
    """The monitor's flags of this step and the contract's own set box, for a step record."""
    return {
        "monitor_fired": monitor.fired.astype(np.float64),
        "monitor_fired_lateral": monitor.fired_lateral.astype(np.float64),
        "monitor_fired_gap": monitor.fired_gap.astype(np.float64),
        "monitor_fallback": monitor.fallback.astype(np.float64),
        "monitor_outside": monitor.outside.astype(np.float64),
        "raw_lower": raw[0],
        "raw_upper": raw[1],
    }


@dataclass
class CorrectedObserver(PerceptionView):
    """``h`` + runtime correction in the closed loop (the runner's ``Observer`` protocol).

    Args:
        perception: the learned observer ``h`` (renders the camera, holds lost lanes), or ``h``
            followed by the lane filter (:class:`~percorr.experiment.perceived.FilteredObserver`)
            for a contract fitted on filtered outputs.
        corrector: ``y -> h*(C_J(M^-1(y)))`` over the full state (``STATE_NAMES`` columns):
            the paper's :class:`~percorr.runtime.corrector.RuntimeCorrector` or a
            :class:`~percorr.runtime.value.ValueCorrector`.
        name: the observer's name in results.
        environment: optional online environment inference, recorded each step (not used for
            the correction).
        monitor: optional consistency monitor between the contract and ``C_J``.
    """

    perception: Perception
    corrector: RuntimeCorrector | ValueCorrector
    name: str = "corrected"
    environment: EnvironmentMonitor | None = None
    monitor: ConsistencyMonitor | None = None
    pipeline: CorrectionPipeline = field(init=False)
    known: AccContext = field(default_factory=AccContext, init=False)
    _record: dict[str, FloatArray] = field(default_factory=dict, init=False)

    def __post_init__(self) -> None:
        if tuple(self.corrector.state_names) != STATE_NAMES:
            raise ValueError("the corrector must work on the full state (STATE_NAMES columns)")
        self.pipeline = CorrectionPipeline(self.corrector, monitor=self.monitor)

    def reset(self, batch: int) -> None:
        self.perception.reset(batch)
        self.known.reset(batch)
        self._record = {}
        if self.environment is not None:
            self.environment.reset(batch)
        self.pipeline.reset(batch)

    def select(self, rows: IntArray) -> None:
        """Keep the scenes ``rows`` (in that order); the others leave the batch."""
        self.perception.select(rows)
        self.known.select(rows)
        self.pipeline.select(rows)
        if self.environment is not None:
            self.environment.select(rows)
        self._record = {}

    def observe(
        self, world: World | WorldView, need_frame: bool
    ) -> tuple[FloatArray, Frame | None]:
        y, frame = self.perception.observe(world, need_frame)
        if self.known.batch != y.shape[0]:
            self.reset(y.shape[0])
        v_e = world.ego_speed
        names = getattr(self.pipeline.contract, "y_names", ())
        step = self.pipeline.step(self.contract_input(y, names), self.known.context(y, v_e), v_e)
        self._record = self._step_record(y, step)
        if self.environment is not None:
            self._record.update(self.environment.update(y).record())
        if self.monitor is not None:
            self._record.update(monitor_record(self.monitor, full_box(step.raw_set)))
        grow = getattr(self.pipeline.contract, "last_grow", None)
        if grow is not None and grow.shape[0] == y.shape[0]:  # the adaptive inflation's move
            full = np.zeros((y.shape[0], STATE_DIM))
            full[:, list(SET_COLUMNS)] = grow
            self._record["adapt_grow"] = full
        return step.y_hat, frame

    def _step_record(self, y: FloatArray, step: PipelineStep) -> dict[str, FloatArray]:
        out = step.correction
        assert out.set is not None
        lower = np.full((y.shape[0], STATE_DIM), -np.inf)
        upper = np.full((y.shape[0], STATE_DIM), np.inf)
        cols = self.corrector.cols
        lower[:, cols] = out.set.lower
        upper[:, cols] = out.set.upper
        record = {
            "y_h": y,
            "y_hat": step.y_hat,
            "x_hat": out.x_hat,
            "set_lower": lower,
            "set_upper": upper,
            "fallback": out.fallback.astype(np.float64),
        }
        return record

    def after_control(self, u: FloatArray, memory: ControllerMemory, dt: float) -> None:
        """Keep the controller's lead-speed estimate, advance odometry by one step and move the
        monitor's sets through the applied controls."""
        self.forward_control(u, memory, dt)
        v_e = self._record["x_hat"][:, V_E] if self._record else 0.0
        self.known.advance(v_e, memory.lead_speed, dt)
        self.pipeline.feedback(u)

    def step_record(self) -> dict[str, FloatArray]:
        """This step's ``y_h``, ``y_hat``, ``x_hat`` (B, 7), set box (B, 7) and fallback (B,);
        with ``environment``, also the ``env_*`` estimate; with ``monitor``, its flags and the
        raw set box (see the module docstring)."""
        return dict(self._record)
