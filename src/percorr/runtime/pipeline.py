"""One object between a perception module and a controller, driven step by step.

Each step of B scenes::

    step = pipeline.step(y, context, v_e)   # y: what the contract reads; context: what the car
                                            # knows of the state columns the contract lacks
    controls = my_controller(step.y_hat)    # the controller sees the corrected observation
    pipeline.feedback(controls)             # the applied controls (the monitor moves its sets)

Inside: the contract predicts ``M^-1(y)``; the :class:`~percorr.runtime.monitor.ConsistencyMonitor`
(optional) compares it with last step's set moved through the car's motion and hands on the set to
use; the corrector (:class:`~percorr.runtime.corrector.RuntimeCorrector` for the paper's
``C_J``, or :class:`~percorr.runtime.value.ValueCorrector`) picks ``x_hat`` in it and returns
``h*(x_hat)``.

:class:`AccContext` is what percorr's own car knows for the 7-column ACC state of
:mod:`percorr.types`: odometry for ``p_E`` and ``v_E``, the controller's lead-speed estimate for
``v_F``, h's gap for ``d_F``. Another system passes its own ``(B, S)`` context, finite in every
column the contract does not predict (NaN there is a :class:`~percorr.errors.ConfigError`).

Example (any contract over ``theta, d_L, d_F``, an invariant set, a car)::

    pipeline = CorrectionPipeline(RuntimeCorrector(contract, R))
    known = AccContext()
    pipeline.reset(B); known.reset(B)
    for t in range(T):
        step = pipeline.step(y[t], known.context(y[t], v_e[t]), v_e[t])
        u, memory = controller.act(step.y_hat, v_e[t], memory, dt)
        pipeline.feedback(u)
        known.advance(v_e[t], memory.lead_speed, dt)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from percorr.contracts.sets import Contract, SampleSet
from percorr.errors import ConfigError
from percorr.runtime.corrector import Correction
from percorr.runtime.monitor import ConsistencyMonitor
from percorr.types import (
    D_F,
    P_E,
    P_F,
    STATE_DIM,
    V_E,
    V_F,
    Y_D_F,
    BoolArray,
    FloatArray,
    IntArray,
)

__all__ = ["AccContext", "CorrectionPipeline", "PipelineStep", "SetCorrector"]

_MONITOR_COLUMNS = ("theta", "d_L", "d_F")  # what ConsistencyMonitor.filter reads


class SetCorrector(Protocol):
    """A corrector that picks ``x_hat`` in a given set (both of percorr's correctors are)."""

    contract: Contract
    calibrated: bool

    def correct_set(
        self, pset: SampleSet, y: FloatArray, context: FloatArray | None = None
    ) -> Correction: ...


@dataclass(frozen=True, eq=False)
class PipelineStep:
    """What :meth:`CorrectionPipeline.step` returns for B scenes.

    Attributes:
        correction: the corrector's :class:`~percorr.runtime.corrector.Correction` (``x_hat``,
            ``y_hat``, the set used, the ``C_J`` fallback flags).
        raw_set: the contract's own set ``M^-1(y)``, before the monitor.
        fired: ``(B,) bool`` the monitor found this step's sets disjoint (``None`` without one).
        fallback_mode: ``(B,) bool`` the monitor's fallback mode (``None`` without one).
    """

    correction: Correction
    raw_set: SampleSet
    fired: BoolArray | None = None
    fallback_mode: BoolArray | None = None

    @property
    def y_hat(self) -> FloatArray:
        """``(B, dy)`` the observation for the controller."""
        assert self.correction.y_hat is not None
        return self.correction.y_hat


class CorrectionPipeline:
    """Contract, optional consistency monitor and corrector, run one step at a time.

    Args:
        corrector: picks ``x_hat`` in the set (its ``contract`` predicts the sets).
        monitor: optional temporal-consistency monitor; it needs the odometry speed in
            :meth:`step` and the applied controls in :meth:`feedback`.
    """

    def __init__(self, corrector: SetCorrector, *, monitor: ConsistencyMonitor | None = None):
        for attr in ("contract", "calibrated", "correct_set"):
            if not hasattr(corrector, attr):
                raise ConfigError(
                    f"the pipeline's corrector needs .{attr} (a RuntimeCorrector or "
                    f"ValueCorrector), {type(corrector).__name__} has none"
                )
        if monitor is not None:
            names = tuple(corrector.contract.x_names)
            if names != _MONITOR_COLUMNS:
                raise ConfigError(
                    f"the consistency monitor moves sets over {list(_MONITOR_COLUMNS)} through "
                    f"the car's motion; this contract covers {list(names)}: fit it over those "
                    "columns, or run the pipeline without monitor="
                )
        self.corrector = corrector
        self.monitor = monitor

    @property
    def contract(self) -> Contract:
        return self.corrector.contract

    def reset(self, batch: int) -> None:
        """Start ``batch`` new scenes."""
        if self.monitor is not None:
            self.monitor.reset(batch)
        reset = getattr(self.contract, "reset", None)  # a contract with per-scene state
        if callable(reset):
            reset(batch)

    def select(self, rows: IntArray) -> None:
        """Keep the scenes ``rows`` (in that order); the others leave the batch."""
        if self.monitor is not None:
            self.monitor.select(rows)
        select = getattr(self.contract, "select", None)
        if callable(select):
            select(rows)

    def step(
        self, y: FloatArray, context: FloatArray | None = None, v_e: FloatArray | None = None
    ) -> PipelineStep:
        """Correct one step.

        Args:
            y: ``(B, dy)`` what the contract reads (h's observation, or more columns).
            context: ``(B, S)`` the full state as far as the car knows it; the corrector uses
                the columns the contract does not predict.
            v_e: ``(B,)`` [m/s] odometry speed (needed with a monitor).
        """
        y = np.asarray(y, dtype=np.float64)
        if self.monitor is not None:
            if v_e is None:
                raise ConfigError("a pipeline with a monitor needs the odometry speed v_e")
            self.monitor.begin_step(v_e)
            self.monitor.check_domain(y)
        raw = self.contract.predict_set(y, calibrated=self.corrector.calibrated)
        used = raw if self.monitor is None else self.monitor.filter(raw)
        out = self.corrector.correct_set(used, y, context)
        if self.monitor is None:
            return PipelineStep(out, raw)
        return PipelineStep(out, raw, self.monitor.fired.copy(), self.monitor.fallback.copy())

    def feedback(self, controls: FloatArray) -> None:
        """The controls ``(B, 3)`` applied after this step's observation."""
        if self.monitor is not None:
            self.monitor.end_step(np.asarray(controls, dtype=np.float64))


@dataclass
class AccContext:
    """What the ACC car knows of its state (module docstring), for B scenes.

    ``p_E`` integrates the odometry speed from the episode's start; ``v_F`` is the controller's
    lead-speed estimate after its last step (the ego speed before the first, as a controller
    assumes with no lead tracked); ``d_F`` is h's gap and ``p_F = p_E + d_F``.
    """

    odometry: FloatArray = field(default_factory=lambda: np.zeros(0))
    lead_speed: FloatArray | None = None

    @property
    def batch(self) -> int:
        return int(self.odometry.shape[0])

    def reset(self, batch: int) -> None:
        self.odometry = np.zeros(batch)
        self.lead_speed = None

    def select(self, rows: IntArray) -> None:
        """Keep the scenes ``rows`` (in that order)."""
        self.odometry = self.odometry[rows]
        if self.lead_speed is not None:
            self.lead_speed = self.lead_speed[rows]

    def context(self, y: FloatArray, v_e: FloatArray) -> FloatArray:
        """``(B, 7)`` the state as the car knows it, from h's ``y (B, 3)`` and odometry
        ``v_e (B,)``; ``theta`` and ``d_L`` are 0 (the contract predicts them)."""
        b = y.shape[0]
        ctx = np.zeros((b, STATE_DIM))
        ctx[:, P_E] = self.odometry
        ctx[:, V_E] = v_e
        ctx[:, V_F] = v_e if self.lead_speed is None else self.lead_speed
        ctx[:, D_F] = y[:, Y_D_F]
        ctx[:, P_F] = ctx[:, P_E] + ctx[:, D_F]
        return ctx

    def advance(self, v_e: FloatArray | float, lead_speed: FloatArray, dt: float) -> None:
        """After the controller's step: its lead-speed estimate ``(B,)`` and ``dt`` seconds of
        odometry at ``v_e`` [m/s]."""
        self.lead_speed = np.asarray(lead_speed, dtype=np.float64).copy()
        self.odometry = self.odometry + v_e * dt
