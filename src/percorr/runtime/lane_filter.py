"""A lane filter over h's outputs: one batched Kalman filter per scene on ``(theta, d_L, kappa)``.

In fog the lane network's ``d_L`` errs by metres, but from one frame to the next its errors are
nearly independent (lag-one correlation below 0.1 in the densest fog of D), while the true
``(theta, d_L)`` moves in a way the car largely knows: its own motion over a step comes from
odometry and the applied controls (:class:`~percorr.runtime.motion.ChassisTracker`), and only
the lane's curvature ``kappa`` is unknown, bounded by ``kappa_max``. The filter therefore

* **predicts** with :func:`~percorr.runtime.motion.lane_step` for the step's displacement
  ``(dx, dy, dpsi)`` and its current curvature estimate, linearised for the covariance, with
  process noise per metre travelled (a random walk on ``kappa``; model slack on ``theta`` and
  ``d_L``), and keeps ``kappa`` inside ``[-kappa_max, kappa_max]``;
* **starts** from a prior on the lane centre, heading along the lane, with the spread of D's
  initial states (``p_init``; D's scenes start up to 1.1 m off-centre), and a pessimistic first
  guess of the measurement noise (``r_init``), so that one wild foggy frame cannot place it;
* **updates** with h's ``(theta, d_L)`` on the frames where h fitted lanes (otherwise h only
  repeats its last value) and that a car still on the road can show (``|d_L| <= clip_d``,
  ``|theta| <= clip_theta``; an episode ends at ``|d_L| = 1.75 m``), with a measurement noise
  learned online from the innovations (a running, then exponential, average of their squares
  minus the predicted spread, floored at ``r_min``): clear frames are trusted, foggy ones are not.

``d_F`` passes through unchanged. Beside its estimates the filter reports how far it trusts them
(:attr:`LaneFilter.features`): the posterior std of ``d_L`` and the learned measurement noise.
The filter reads only h's outputs, odometry and the controls the
controller applied; never the true state. It is deterministic (no random draws).

A contract for the filtered pipeline is fitted on D collected through the same filter
(``percorr collect --lane-filter``); its observation columns are :data:`FILTERED_Y_COLUMNS`, so
that a contract always declares which pipeline it belongs to (:func:`uses_lane_filter`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Final

import numpy as np

from percorr.errors import ConfigError
from percorr.runtime.motion import ChassisModel, ChassisTracker, MotionBounds, lane_step
from percorr.types import CONFIDENCE_PREFIX, Y_D_L, Y_THETA, BoolArray, FloatArray, IntArray

__all__ = ["FILTERED_Y_COLUMNS", "LaneFilter", "LaneFilterConfig", "uses_lane_filter"]

# What a contract of the filtered pipeline reads: the filtered (theta, d_L), h's d_F, and the
# filter's own view of how good its d_L is (posterior std, and the measurement noise it has
# learned from the innovations): fog shows in these, so the contract can tell clear frames from
# foggy ones that happen to give the same estimate.
FILTERED_Y_COLUMNS: Final = ("yf_theta", "yf_d_L", "y_d_F", "yf_sd_d_L", "yf_noise_d_L")


def uses_lane_filter(y_names: Sequence[str]) -> bool:
    """Whether a contract with observation columns ``y_names`` expects the filtered pipeline
    (h's confidence columns, ``c_*``, may follow either pipeline's columns)."""
    names = tuple(n for n in y_names if not n.startswith(CONFIDENCE_PREFIX))
    if names == FILTERED_Y_COLUMNS:
        return True
    if any(n.startswith("yf_") for n in names):
        raise ConfigError(
            f"observation columns {list(names)} mix filtered and raw outputs; "
            f"expected {list(FILTERED_Y_COLUMNS)} for the lane filter"
        )
    return False


@dataclass(frozen=True)
class LaneFilterConfig:
    """Noise model of the lane filter (SI units; process noise per metre travelled).

    Chosen on D's own collection run (contract weathers), never on W1-W6.
    """

    q_theta: float = 2e-3  # [rad/m] heading slack of the motion model
    q_d: float = 0.02  # [m/m] offset slack of the motion model
    q_kappa: float = 2e-4  # [1/m^2] random walk of the lane curvature
    innovation_ema: float = 0.02  # weight of the newest squared innovation (about 2.5 s at 20 Hz)
    prior_steps: int = 10  # r_init weighs as much as this many squared innovations
    r_min: tuple[float, float] = (0.02**2, 0.1**2)  # [rad^2, m^2] floor of the noise (theta, d_L)
    r_init: tuple[float, float] = (0.3**2, 1.5**2)  # [rad^2, m^2] noise assumed at first
    p_init: tuple[float, float] = (0.1**2, 0.65**2)  # [rad^2, m^2] prior spread about the centre
    clip_theta: float = 0.3  # [rad] measurements beyond +-clip_theta are dropped
    clip_d: float = 2.0  # [m] and beyond +-clip_d
    reject: bool = True  # (False: clipped to the bounds instead)
    bounds: MotionBounds = field(default_factory=MotionBounds)

    def __post_init__(self) -> None:
        for name in ("q_theta", "q_d", "q_kappa", "clip_theta", "clip_d"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f"LaneFilterConfig.{name} must be positive, got {value}")
        if self.prior_steps < 1:
            raise ConfigError(f"LaneFilterConfig.prior_steps must be >= 1, got {self.prior_steps}")
        if not 0.0 < self.innovation_ema <= 1.0:
            raise ConfigError(
                f"LaneFilterConfig.innovation_ema must be in (0, 1], got {self.innovation_ema}"
            )
        for name in ("r_min", "r_init", "p_init"):
            pair = getattr(self, name)
            if len(pair) != 2 or not all(math.isfinite(v) and v > 0.0 for v in pair):
                raise ConfigError(f"LaneFilterConfig.{name} must be two positive numbers")


@dataclass
class LaneFilter:
    """Batched Kalman filter on ``(theta, d_L, kappa)`` (module docstring), replaying the
    car's ``chassis`` model for the prediction.

    Per step: :meth:`update` with h's ``y (B, 3)`` and odometry, then :meth:`control` with the
    applied controls ``(B, 3)``; the next :meth:`update` first predicts through them.
    """

    chassis: ChassisModel
    config: LaneFilterConfig = LaneFilterConfig()
    z: FloatArray = field(default_factory=lambda: np.zeros((0, 3)), init=False)
    P: FloatArray = field(default_factory=lambda: np.zeros((0, 3, 3)), init=False)
    _noise: FloatArray = field(default_factory=lambda: np.zeros((0, 2)), init=False)
    _r: FloatArray = field(default_factory=lambda: np.zeros((0, 2)), init=False)
    _tracker: ChassisTracker = field(init=False)
    _pending: FloatArray | None = field(default=None, init=False)
    _started: bool = field(default=False, init=False)
    _updates: int = field(default=0, init=False)

    def __post_init__(self) -> None:
        self._tracker = ChassisTracker(self.chassis)

    def reset(self, batch: int) -> None:
        self.z = np.zeros((batch, 3))
        self.P = np.zeros((batch, 3, 3))
        self._noise = np.zeros((batch, 2))
        self._r = np.zeros((batch, 2))
        self._pending = None
        self._started = False

    def select(self, rows: IntArray) -> None:
        """Keep the scenes ``rows`` (in that order); the others leave the batch."""
        b = self.z.shape[0]
        if b == 0:
            return
        self.z, self.P = self.z[rows], self.P[rows]
        self._noise, self._r = self._noise[rows], self._r[rows]
        self._tracker.select(rows)
        if self._pending is not None:
            self._pending = self._pending[rows]

    @property
    def std(self) -> FloatArray:
        """``(B, 2)`` the filter's own standard deviations of ``(theta, d_L)``."""
        return np.sqrt(np.diagonal(self.P, axis1=1, axis2=2)[:, :2])

    def features(self, y_out: FloatArray) -> FloatArray:
        """``(B, 5)`` contract input in the order of :data:`FILTERED_Y_COLUMNS`, from the
        :meth:`update` output ``y_out (B, 3)`` of this step."""
        return np.column_stack([y_out, self.std[:, 1], np.sqrt(self._r[:, 1])])

    def _start(self, b: int, v_e: FloatArray) -> None:
        cfg = self.config
        self._tracker.reset(v_e)
        self.z = np.zeros((b, 3))  # prior: on the centre line, heading along the lane
        self.P = np.zeros((b, 3, 3))
        self.P[:, 0, 0], self.P[:, 1, 1] = cfg.p_init
        self.P[:, 2, 2] = cfg.bounds.kappa_max**2
        self._noise = np.tile(np.asarray(cfg.r_init, dtype=np.float64), (b, 1))
        self._started = True
        self._updates = 0

    def _predict(self, u: FloatArray, v_e: FloatArray) -> None:
        cfg = self.config
        dx, dy, dpsi = self._tracker.displacement(u)
        self._tracker.advance(u, v_e)
        z = self.z
        theta, d = lane_step(z[:, 0], z[:, 1], dx, dy, dpsi, z[:, 2])
        b = z.shape[0]
        F = np.zeros((b, 3, 3))
        F[:, 0, 0] = F[:, 1, 1] = F[:, 2, 2] = 1.0
        F[:, 0, 2] = -dx
        F[:, 1, 0] = dx
        F[:, 1, 2] = -0.5 * dx * dx
        travel = np.abs(dx)
        Q = np.zeros((b, 3, 3))
        Q[:, 0, 0] = (cfg.q_theta * travel) ** 2
        Q[:, 1, 1] = (cfg.q_d * travel) ** 2
        Q[:, 2, 2] = (cfg.q_kappa * travel) ** 2
        self.z = np.stack([theta, d, z[:, 2]], axis=1)
        self.P = F @ self.P @ F.transpose(0, 2, 1) + Q

    def update(self, y: FloatArray, v_e: FloatArray, seen: BoolArray | None = None) -> FloatArray:
        """Filter one step of h's observations ``y (B, 3)`` with odometry ``v_e (B,)``; returns
        ``y`` with ``theta`` and ``d_L`` replaced by the filter's estimates.

        ``seen (B,)`` (default: all): rows where h fitted lanes on this frame. Elsewhere h only
        repeats its last value, which is no new measurement: those rows are predicted only.
        """
        y = np.asarray(y, dtype=np.float64)
        cfg = self.config
        meas = np.column_stack(
            [
                np.clip(y[:, Y_THETA], -cfg.clip_theta, cfg.clip_theta),
                np.clip(y[:, Y_D_L], -cfg.clip_d, cfg.clip_d),
            ]
        )
        if not self._started or self.z.shape[0] != y.shape[0]:
            self._start(y.shape[0], np.asarray(v_e, dtype=np.float64))
        elif self._pending is not None:
            self._predict(self._pending, np.asarray(v_e, dtype=np.float64))
        self._pending = None
        use = np.ones(y.shape[0], dtype=bool) if seen is None else np.asarray(seen, dtype=bool)
        if cfg.reject:  # a fit that puts the car off the road or across it is no measurement
            use &= (np.abs(y[:, Y_THETA]) <= cfg.clip_theta) & (np.abs(y[:, Y_D_L]) <= cfg.clip_d)
        nu = np.where(use[:, None], meas - self.z[:, :2], 0.0)
        spread = np.diagonal(self.P, axis1=1, axis2=2)[:, :2]
        # a running mean of the squared innovations (r_init counting as prior_steps of them),
        # an exponential average once it spans 1 / innovation_ema steps
        self._updates += 1
        a = max(cfg.innovation_ema, 1.0 / (self._updates + cfg.prior_steps))
        self._noise = np.where(use[:, None], (1.0 - a) * self._noise + a * nu * nu, self._noise)
        r = np.maximum(self._noise - spread, np.asarray(cfg.r_min))
        S = self.P[:, :2, :2] + r[:, :, None] * np.eye(2)
        self._r = r
        K = self.P[:, :, :2] @ np.linalg.inv(S)
        K[~use] = 0.0
        self.z = self.z + np.einsum("bij,bj->bi", K, nu)
        k = cfg.bounds.kappa_max
        self.z[:, 2] = np.clip(self.z[:, 2], -k, k)
        self.P = self.P - K @ self.P[:, :2, :]
        self.P = 0.5 * (self.P + self.P.transpose(0, 2, 1))
        out = y.copy()
        out[:, Y_THETA] = self.z[:, 0]
        out[:, Y_D_L] = self.z[:, 1]
        return out

    def control(self, u: FloatArray) -> None:
        """The controls ``(B, 3)`` applied after the last :meth:`update`."""
        self._pending = np.asarray(u, dtype=np.float64).copy()
