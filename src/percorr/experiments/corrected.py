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

Optionally (``environment``, off by default) it also infers the weather from h's last
observations (:class:`~percorr.contracts.environment.EnvironmentMonitor`) and adds the estimate
to the step record (``env_mean``, ``env_lower``, ``env_upper``, ``env_outside``,
``env_hull_distance``). The estimate is only recorded: ``y_hat`` and everything the controller
receives are the same with or without it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from percorr.contracts import RuntimeCorrector
from percorr.contracts.environment import EnvironmentMonitor
from percorr.control import ControllerMemory
from percorr.experiments.lane_filter import FilteredObserver, PerceptionView
from percorr.perception import LearnedObserver
from percorr.sim.camera import Frame
from percorr.sim.world import World
from percorr.types import D_F, P_E, P_F, STATE_DIM, STATE_NAMES, V_E, V_F, Y_D_F, FloatArray

__all__ = ["CorrectedObserver", "Perception"]

Perception = LearnedObserver | FilteredObserver  # h, or h followed by the lane filter


@dataclass
class CorrectedObserver(PerceptionView):
    """``h`` + runtime correction in the closed loop (the runner's ``Observer`` protocol).

    Args:
        perception: the learned observer ``h`` (renders the camera, holds lost lanes), or ``h``
            followed by the lane filter (:class:`~percorr.experiments.lane_filter.FilteredObserver`)
            for a contract fitted on filtered outputs.
        corrector: ``y -> h*(C_J(M^-1(y)))`` over the full state (``STATE_NAMES`` columns).
        name: the observer's name in results.
        environment: optional online environment inference, recorded each step (not used for
            the correction).
    """

    perception: Perception
    corrector: RuntimeCorrector
    name: str = "corrected"
    environment: EnvironmentMonitor | None = None
    _odometry: FloatArray = field(default_factory=lambda: np.zeros(0), init=False)
    _lead_speed: FloatArray | None = field(default=None, init=False)
    _record: dict[str, FloatArray] = field(default_factory=dict, init=False)

    def __post_init__(self) -> None:
        if tuple(self.corrector.state_names) != STATE_NAMES:
            raise ValueError("the corrector must work on the full state (STATE_NAMES columns)")

    def reset(self, batch: int) -> None:
        self.perception.reset(batch)
        self._odometry = np.zeros(batch)
        self._lead_speed = None
        self._record = {}
        if self.environment is not None:
            self.environment.reset(batch)

    def context(self, y: FloatArray, v_e: FloatArray) -> FloatArray:
        """``(B, 7)`` state columns the car knows itself (see the module docstring)."""
        b = y.shape[0]
        ctx = np.zeros((b, STATE_DIM))
        ctx[:, P_E] = self._odometry
        ctx[:, V_E] = v_e
        ctx[:, V_F] = v_e if self._lead_speed is None else self._lead_speed
        ctx[:, D_F] = y[:, Y_D_F]
        ctx[:, P_F] = ctx[:, P_E] + ctx[:, D_F]
        return ctx

    def observe(self, world: World, need_frame: bool) -> tuple[FloatArray, Frame | None]:
        y, frame = self.perception.observe(world, need_frame)
        if self._odometry.shape[0] != y.shape[0]:
            self.reset(y.shape[0])
        out = self.corrector.correct(self.contract_input(y), self.context(y, world.ego_speed))
        assert out.y_hat is not None and out.set is not None
        lower = np.full((y.shape[0], STATE_DIM), -np.inf)
        upper = np.full((y.shape[0], STATE_DIM), np.inf)
        cols = self.corrector.cols
        lower[:, cols] = out.set.lower
        upper[:, cols] = out.set.upper
        self._record = {
            "y_h": y,
            "y_hat": out.y_hat,
            "x_hat": out.x_hat,
            "set_lower": lower,
            "set_upper": upper,
            "fallback": out.fallback.astype(np.float64),
        }
        if self.environment is not None:
            self._record.update(self.environment.update(y).record())
        return out.y_hat, frame

    def after_control(self, u: FloatArray, memory: ControllerMemory, dt: float) -> None:
        """Keep the controller's lead-speed estimate and advance odometry by one step."""
        self.forward_control(u, memory, dt)
        self._lead_speed = np.asarray(memory.lead_speed, dtype=np.float64).copy()
        v_e = self._record["x_hat"][:, V_E] if self._record else 0.0
        self._odometry = self._odometry + v_e * dt

    def step_record(self) -> dict[str, FloatArray]:
        """This step's ``y_h``, ``y_hat``, ``x_hat`` (B, 7), set box (B, 7) and fallback (B,);
        with ``environment``, also the ``env_*`` estimate (see the module docstring)."""
        return dict(self._record)
