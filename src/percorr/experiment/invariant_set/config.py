"""Configuration of the computation of ``R``: grids, bounds and disturbances.

:class:`InvariantConfig` holds the lateral ``(d_L, theta)`` grid [m, rad], the longitudinal
``(v_E, v_F)`` grid [m/s], the gap search [m] and the disturbance bounds (lead braking and
acceleration [m/s^2], tracks, controllers); :data:`Progress` is the progress callback
``(stage, done, total)`` the computation and the checks report to.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from percorr.errors import ConfigError
from percorr.sim.track import resolve_track
from percorr.types import LANE_WIDTH, FloatArray

Progress = Callable[[str, int, int], None]


@dataclass(frozen=True)
class InvariantConfig:
    """Grids, bounds and disturbances of the computation. SI units, radians.

    ``quick()`` gives a coarse version (seconds instead of a minute) for tests and smoke runs.
    """

    # lateral grid and bounds
    d_max: float = 1.75  # [m] lateral grid half-width (the lane half-width)
    d_nodes: int = 101  # nodes along d_L
    theta_max: float = 0.45  # [rad] heading grid half-width
    theta_nodes: int = 111  # nodes along theta
    theta_limit: float = 0.4  # [rad] theta_lim, the largest |theta| allowed in R
    d_limit: float = 1.70  # [m] d_lim, the largest |d_L| allowed in R (< L/2)
    lateral_speeds: tuple[float, ...] = (
        0.5,
        1.0,
        2.0,
        4.0,
        7.0,
        10.0,
        13.0,
        16.0,
        19.0,
        22.0,
        24.0,
    )
    lateral_pedals: tuple[str, ...] = ("brake", "throttle")  # pedal extremes per lateral sample
    dp_tol: float = 1e-4  # [m] stop when no node value moves more than this
    dp_max_iter: int = 2000
    # longitudinal grid and bounds
    v_e_max: float = 24.0  # [m/s]
    v_e_nodes: int = 25
    v_f_max: float = 30.0  # [m/s]
    v_f_nodes: int = 31
    min_gap: float = 0.5  # [m] smallest bumper gap R allows (R is inside d_F > W)
    gap_search_max: float = 100.0  # [m] largest start gap tried for g(v_E, v_F)
    gap_ladder: int = 21  # start gaps per round of the search
    gap_rounds: int = 3  # rounds (each divides the bracket by gap_ladder - 1)
    horizon: float = 12.0  # [s] length of the longitudinal traces
    # disturbances
    lead_brake: float = 8.0  # [m/s^2] hardest lead braking (RSS a_brake_max)
    lead_accel: float = 3.5  # [m/s^2] strongest lead acceleration (RSS a_accel)
    tracks: tuple[str, ...] = ("T2", "T3", "T1")  # lanes whose curvature the lateral part samples
    controllers: tuple[str, ...] = ("C1", "C2", "C3")

    def __post_init__(self) -> None:
        pos = ("d_max", "theta_max", "d_limit", "theta_limit", "v_e_max", "v_f_max")
        for name in (*pos, "gap_search_max", "horizon", "dp_tol", "lead_brake", "lead_accel"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f"InvariantConfig.{name} must be positive, got {value!r}")
        for name in ("d_nodes", "theta_nodes", "v_e_nodes", "v_f_nodes", "gap_ladder"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 3):
                raise ConfigError(f"InvariantConfig.{name} must be an integer >= 3, got {value!r}")
        if not (isinstance(self.dp_max_iter, int) and self.dp_max_iter >= 1):
            raise ConfigError("InvariantConfig.dp_max_iter must be a positive integer")
        if not (isinstance(self.gap_rounds, int) and self.gap_rounds >= 1):
            raise ConfigError("InvariantConfig.gap_rounds must be a positive integer")
        if not self.d_limit < min(self.d_max, 0.5 * LANE_WIDTH):
            raise ConfigError(
                f"d_limit ({self.d_limit}) must be below d_max ({self.d_max}) and L/2"
            )
        if not self.theta_limit <= self.theta_max < 0.5 * math.pi:
            raise ConfigError(
                f"need theta_limit ({self.theta_limit}) <= theta_max ({self.theta_max}) < pi/2"
            )
        if not (math.isfinite(self.min_gap) and self.min_gap >= 0.0):
            raise ConfigError(f"min_gap must be >= 0, got {self.min_gap!r}")
        if not self.lateral_speeds or any(
            not (math.isfinite(v) and 0.0 < v <= self.v_e_max) for v in self.lateral_speeds
        ):
            raise ConfigError("lateral_speeds must be non-empty and in (0, v_e_max]")
        bad = set(self.lateral_pedals) - {"controller", "brake", "throttle"}
        if not self.lateral_pedals or bad:
            raise ConfigError(f"lateral_pedals must be from controller, brake, throttle: {bad}")
        if not self.controllers:
            raise ConfigError("need at least one controller")
        if not self.tracks:
            raise ConfigError("need at least one track")
        for name in self.tracks:
            resolve_track(name)  # raises ConfigError for unknown names

    @classmethod
    def quick(cls) -> InvariantConfig:
        """A coarse configuration (a few seconds): for tests and smoke runs."""
        return cls(
            d_nodes=41,
            theta_nodes=41,
            lateral_speeds=(1.0, 4.0, 10.0, 16.0, 24.0),
            lateral_pedals=("controller",),
            v_e_nodes=9,
            v_f_nodes=7,
            gap_ladder=11,
            gap_rounds=2,
            dp_tol=1e-3,
        )

    @property
    def station_excess(self) -> float:
        """Largest relative excess of the ego's station rate over its speed on ``tracks``.

        ``ds/dt = v cos(theta) / (1 - kappa d) <= v / (1 - kappa_max L / 2)``.
        """
        k_max = max(resolve_track(t).max_abs_curvature for t in self.tracks)
        return 1.0 / (1.0 - 0.5 * LANE_WIDTH * k_max) - 1.0

    def axes(self) -> dict[str, FloatArray]:
        """The four grid axes: ``d``, ``theta``, ``v_e``, ``v_f``."""
        return {
            "d": np.linspace(-self.d_max, self.d_max, self.d_nodes),
            "theta": np.linspace(-self.theta_max, self.theta_max, self.theta_nodes),
            "v_e": np.linspace(0.0, self.v_e_max, self.v_e_nodes),
            "v_f": np.linspace(0.0, self.v_f_max, self.v_f_nodes),
        }
