"""A system's state layout and constants, in one value: what the risk, the invariant set and the
corrector must agree on.

percorr's own case study is adaptive cruise control with lane keeping on a 3.5 m lane with a
4.79 m car (:data:`ACC`, the preset ``"acc"``); another system (another simulator, a real car)
names its own layout and constants in a :class:`SystemSpec` and passes it where a default would
otherwise assume the ACC's:

* :meth:`~percorr.runtime.risk.RiskFunction.paper` (``system=``): the paper's ``J`` with the
  system's lane width and vehicle length, over its state columns;
* :class:`~percorr.runtime.corrector.RuntimeCorrector` (``system=``): the state layout, the
  perfect observer :meth:`SystemSpec.observe` and the default risk;
* :class:`~percorr.runtime.invariant.GridInvariantSet` (``state_names=``, ``lane_width=``);
* the contract's card (``percorr fit-ppc --system``) records the spec it was fitted for.

Example (a highway car: 4 m lanes, 5 m cars, a 100 m sensor; the ACC's column names)::

    HIGHWAY = SystemSpec("highway", lane_width=4.0, vehicle_length=5.0, sensor_range=100.0)
    corrector = RuntimeCorrector(contract, R, system=HIGHWAY)
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Final

import numpy as np

from percorr.errors import ConfigError
from percorr.types import (
    LANE_WIDTH,
    NO_LEAD_DISTANCE,
    OBS_NAMES,
    SENSOR_RANGE,
    STATE_NAMES,
    VEHICLE_LENGTH,
    FloatArray,
    observation_from_state,
)

__all__ = ["ACC", "SYSTEM_PRESETS", "SystemSpec", "resolve_system"]


@dataclass(frozen=True)
class SystemSpec:
    """State layout and constants of a lane-keeping, lead-following system.

    Attributes:
        name: a label (recorded in contract cards).
        state_names: the full state's columns, in order (``S`` of them).
        observation: the state columns the perfect observer ``h*`` reports, in order (what the
            controller reads).
        lane_width: ``L`` [m]; a lane departure is ``|lateral| >= L / 2``.
        vehicle_length: ``W`` [m]; a collision is ``gap <= W`` (gap centre to centre).
        sensor_range: [m] gap beyond which ``h*`` reports "no lead" (``None``: never).
        no_lead_distance: [m] the gap value ``h*`` reports for "no lead"; must exceed twice
            the sensor range.
        heading, lateral, gap: the state columns holding the relative heading [rad], the
            lateral offset [m] and the gap to the lead [m] (``None`` where the system has none).
    """

    name: str
    state_names: tuple[str, ...] = STATE_NAMES
    observation: tuple[str, ...] = OBS_NAMES
    lane_width: float = LANE_WIDTH  # [m]
    vehicle_length: float = VEHICLE_LENGTH  # [m]
    sensor_range: float | None = SENSOR_RANGE  # [m]
    no_lead_distance: float = NO_LEAD_DISTANCE  # [m]
    heading: str | None = "theta"
    lateral: str | None = "d_L"
    gap: str | None = "d_F"

    def __post_init__(self) -> None:
        names = tuple(str(c) for c in self.state_names)
        obs = tuple(str(c) for c in self.observation)
        object.__setattr__(self, "state_names", names)
        object.__setattr__(self, "observation", obs)
        if not names or len(set(names)) != len(names):
            raise ConfigError(f"SystemSpec.state_names must be unique and not empty: {names}")
        missing = [c for c in obs if c not in names]
        if not obs or missing:
            raise ConfigError(
                f"SystemSpec.observation must name state columns; {missing or 'none given'} "
                f"not in {list(names)}"
            )
        for role in ("heading", "lateral", "gap"):
            col = getattr(self, role)
            if col is not None and col not in names:
                raise ConfigError(
                    f"SystemSpec.{role}={col!r} is not a state column of {list(names)} "
                    f"(pass {role}=None if the system has none)"
                )
        for field_name in ("lane_width", "vehicle_length"):
            v = float(getattr(self, field_name))
            if not (math.isfinite(v) and v > 0.0):
                raise ConfigError(f"SystemSpec.{field_name} must be a positive number [m]")
            object.__setattr__(self, field_name, v)
        if self.sensor_range is not None:
            r = float(self.sensor_range)
            if not (math.isfinite(r) and r > 0.0):
                raise ConfigError("SystemSpec.sensor_range must be a positive number [m] or None")
            if not float(self.no_lead_distance) > 2.0 * r:
                raise ConfigError(
                    "SystemSpec.no_lead_distance must exceed twice the sensor range "
                    f"({self.no_lead_distance} <= 2 * {r})"
                )
            object.__setattr__(self, "sensor_range", r)
        object.__setattr__(self, "no_lead_distance", float(self.no_lead_distance))

    # -- layout ----------------------------------------------------------------------------
    @property
    def dim(self) -> int:
        """``S``, the number of state columns."""
        return len(self.state_names)

    def index(self, column: str) -> int:
        """The position of a state column (``ConfigError`` naming the layout if absent)."""
        if column not in self.state_names:
            raise ConfigError(f"{column!r} is not a state column of {list(self.state_names)}")
        return self.state_names.index(column)

    @property
    def is_acc(self) -> bool:
        """Whether this is the ACC layout with the ACC's constants (percorr's own case)."""
        return self == ACC

    # -- the perfect observer --------------------------------------------------------------
    def observe(self, x: FloatArray) -> FloatArray:
        """``h*``: ``(..., S)`` states -> ``(..., len(observation))`` observations.

        The observation columns in order; a gap beyond ``sensor_range`` is reported as
        ``no_lead_distance``. For :data:`ACC` this is
        :func:`percorr.types.observation_from_state` exactly.
        """
        x = np.asarray(x, dtype=np.float64)
        if x.shape[-1] != self.dim:
            raise ConfigError(
                f"{self.name}'s h* reads states of {self.dim} columns "
                f"{list(self.state_names)}, got shape {x.shape}"
            )
        if self.is_acc:
            return observation_from_state(x)
        y = np.stack([x[..., self.index(c)] for c in self.observation], axis=-1)
        if self.gap is not None and self.gap in self.observation and self.sensor_range is not None:
            j = self.observation.index(self.gap)
            far = x[..., self.index(self.gap)] > self.sensor_range
            y[..., j] = np.where(far, self.no_lead_distance, y[..., j])
        return y

    # -- files -----------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (what a contract card records)."""
        return {
            "name": self.name,
            "state_names": list(self.state_names),
            "observation": list(self.observation),
            "lane_width": self.lane_width,
            "vehicle_length": self.vehicle_length,
            "sensor_range": self.sensor_range,
            "no_lead_distance": self.no_lead_distance,
            "heading": self.heading,
            "lateral": self.lateral,
            "gap": self.gap,
        }

    @staticmethod
    def from_dict(d: Mapping[str, Any]) -> SystemSpec:
        """Inverse of :meth:`to_dict`."""
        known = set(SystemSpec.__dataclass_fields__)
        unknown = set(d) - known
        if unknown:
            raise ConfigError(f"unknown SystemSpec field(s) {sorted(unknown)}")
        if "name" not in d:
            raise ConfigError("a SystemSpec needs a name")
        fields = dict(d)
        for k in ("state_names", "observation"):
            if k in fields:
                fields[k] = tuple(fields[k])
        try:
            return SystemSpec(**fields)
        except TypeError as exc:
            raise ConfigError(f"malformed SystemSpec {dict(d)!r} ({exc})") from exc


ACC: Final = SystemSpec("acc")
"""percorr's own system: the 7-column state of :mod:`percorr.types`, a 3.5 m lane, a 4.79 m car,
a 100 m sensor and "no lead" reported as 1000 m."""

SYSTEM_PRESETS: Final[dict[str, SystemSpec]] = {"acc": ACC}


def resolve_system(system: SystemSpec | str) -> SystemSpec:
    """A :class:`SystemSpec` from itself or a preset name (``"acc"``)."""
    if isinstance(system, SystemSpec):
        return system
    if isinstance(system, str) and system in SYSTEM_PRESETS:
        return SYSTEM_PRESETS[system]
    raise ConfigError(
        f"unknown system {system!r}: pass a SystemSpec(...) for your system, or one of the "
        f"presets {sorted(SYSTEM_PRESETS)}"
    )
