"""h, or h followed by the lane filter, as an observer of the closed loop; and what an observer
built on h shares: what the contract reads, the applied controls passed on, h's last frame.

A contract fitted on filtered outputs declares its pipeline through its observation columns
(:data:`~percorr.runtime.lane_filter.FILTERED_Y_COLUMNS`); :func:`perception_for` gives the
perception a contract was fitted for.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from percorr.control import ControllerMemory
from percorr.errors import ConfigError
from percorr.perception import LearnedObserver
from percorr.perception.learned import CONFIDENCE_COLUMNS
from percorr.runtime.lane_filter import (
    FILTERED_Y_COLUMNS,
    LaneFilter,
    LaneFilterConfig,
    uses_lane_filter,
)
from percorr.sim.camera import Frame
from percorr.sim.vehicle import Chassis
from percorr.sim.world import World, WorldView
from percorr.types import FloatArray, IntArray

__all__ = ["FilteredObserver", "PerceptionView", "contract_input", "perception_for"]

_Y_COLUMNS = ("y_theta", "y_d_L", "y_d_F")  # h's observation as a data set names it


def perception_for(
    h: LearnedObserver | FilteredObserver, y_names: Sequence[str]
) -> LearnedObserver | FilteredObserver:
    """The perception pipeline a contract with observation columns ``y_names`` was fitted for:
    ``h`` itself, or ``h`` followed by the lane filter."""
    wanted = uses_lane_filter(y_names)
    if isinstance(h, FilteredObserver):
        if not wanted:
            raise ConfigError(
                f"the contract takes h's raw outputs {list(y_names)}, not the lane filter's"
            )
        return h
    return FilteredObserver(h) if wanted else h


def contract_input(
    perception: LearnedObserver | FilteredObserver, y: FloatArray, names: Sequence[str] = ()
) -> FloatArray:
    """What a contract reads this step, ``(B, len(names))``: its observation columns ``names``
    taken from h's ``y`` (``y_theta``, ``y_d_L``, ``y_d_F``), the lane filter's
    :attr:`FilteredObserver.features` and h's confidence about its frame
    (:data:`~percorr.perception.learned.CONFIDENCE_COLUMNS`), as ``perception`` computed them
    for ``y``. Without ``names``: ``y`` itself, or with the lane filter its features."""
    if not names:
        return perception.features if isinstance(perception, FilteredObserver) else y
    columns: dict[str, FloatArray] = dict(zip(_Y_COLUMNS, y.T, strict=True))
    if isinstance(perception, FilteredObserver):
        columns.update(zip(FILTERED_Y_COLUMNS, perception.features.T, strict=True))
        learned = perception.perception
    else:
        learned = perception
    if any(n in CONFIDENCE_COLUMNS for n in names):
        columns.update(zip(CONFIDENCE_COLUMNS, learned.confidence.T, strict=True))
    missing = [n for n in names if n not in columns]
    if missing:
        raise ConfigError(
            f"the contract reads {missing}, which this perception does not compute "
            f"(it gives {sorted(columns)})"
        )
    return np.column_stack([columns[n] for n in names])


class PerceptionView:
    """The part of an observer built on h that talks to its ``perception`` (h, or h followed by
    the lane filter): what the contract reads, the applied controls passed on, and what the
    episode film draws of h's last frame (lead boxes, detection confidences, lane polylines)."""

    perception: LearnedObserver | FilteredObserver

    def contract_input(self, y: FloatArray, names: Sequence[str] = ()) -> FloatArray:
        """What the contract reads this step (:func:`contract_input`)."""
        return contract_input(self.perception, y, names)

    def forward_control(self, u: FloatArray, memory: ControllerMemory, dt: float) -> None:
        """Pass the applied controls on to the lane filter, if there is one."""
        if isinstance(self.perception, FilteredObserver):
            self.perception.after_control(u, memory, dt)

    @property
    def last_boxes(self) -> FloatArray:
        """h's detected lead boxes at the last step (see :class:`LearnedObserver`)."""
        return self.perception.last_boxes

    @property
    def last_conf(self) -> FloatArray:
        return self.perception.last_conf

    @property
    def last_lanes(self) -> list[list[FloatArray]]:
        return self.perception.last_lanes


@dataclass
class FilteredObserver(PerceptionView):
    """``h`` followed by the lane filter, in the closed loop (the runner's ``Observer``).

    :meth:`observe` returns the filtered ``y (B, 3)`` the controller reads; :attr:`features` holds
    the step's contract input ``(B, 5)`` (:data:`FILTERED_Y_COLUMNS`). Records h's raw output
    each step as ``y_raw`` (:meth:`step_record`).
    """

    perception: LearnedObserver
    config: LaneFilterConfig = field(default_factory=LaneFilterConfig)
    name: str = "filtered"
    lane_filter: LaneFilter = field(init=False)
    _raw: FloatArray = field(default_factory=lambda: np.zeros((0, 3)), init=False)
    features: FloatArray = field(default_factory=lambda: np.zeros((0, 5)), init=False)

    def __post_init__(self) -> None:
        self.lane_filter = LaneFilter(Chassis(), self.config)

    def reset(self, batch: int) -> None:
        self.perception.reset(batch)
        self.lane_filter.reset(batch)
        self._raw = np.zeros((batch, 3))

    def select(self, rows: IntArray) -> None:
        """Keep the scenes ``rows`` (in that order); the others leave the batch."""
        self.perception.select(rows)
        self.lane_filter.select(rows)
        self._raw = self._raw[rows]
        self.features = self.features[rows] if self.features.shape[0] else self.features

    def observe(
        self, world: World | WorldView, need_frame: bool
    ) -> tuple[FloatArray, Frame | None]:
        y, frame = self.perception.observe(world, need_frame)
        self._raw = y
        result = getattr(self.perception, "last_result", None)
        seen = None if result is None else result.lanes.valid
        out = self.lane_filter.update(y, world.ego_speed, seen)
        self.features = self.lane_filter.features(out)
        return out, frame

    def after_control(self, u: FloatArray, memory: ControllerMemory, dt: float) -> None:
        del memory, dt
        self.lane_filter.control(u)

    def step_record(self) -> dict[str, FloatArray]:
        """h's raw ``y (B, 3)`` of this step."""
        return {"y_raw": self._raw}
