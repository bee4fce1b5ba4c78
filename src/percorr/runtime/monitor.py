"""Temporal consistency of the predicted sets, a conformance monitor, and the fallback mode.

A contract that conforms puts the true state in every set it predicts. The car also knows how
it moved between two frames (:class:`~percorr.runtime.motion.ChassisTracker`), and the
road and the lead move within known bounds, so the last step's set, moved through one step
(:func:`~percorr.runtime.motion.propagate_box`), must contain the true state too. Two sets
that both contain it intersect. Each step, per channel (lateral: ``theta, d_L``; longitudinal:
``d_F``):

* the new set ``M^-1(y_t)`` and the propagated set ``P_t`` **agree** (their boxes overlap): the
  set used is the new set, or, with ``tighten``, its intersection with a propagated set:
  ``"last"`` the last step's new set moved one step, ``"all"`` ``P_t`` itself (the running
  intersection of every set since the last firing). An intersection contains the true state
  only if every set in it did. Laterally the propagated set grows with the unknown curvature
  and the new sets are wide and miss the true state a few per cent of the time, so a running
  intersection soon loses it and keeps it lost (it stays inside each new set, so the monitor
  cannot see it): the lateral default is ``"off"``. For the gap the propagation is tight on
  the side that matters (the lead never moves backwards: the smallest gap can shrink only by
  the ego's own travel), while far-range sets in fog reach below the collision distance
  (lower bounds of -30 m with the lead 60 m ahead); the gap default is ``"all"``, which keeps
  the largest lower bound seen, reduced by the ego's travel since. ``"vote"`` takes each face
  as the ``(m + 1)``-th tightest among the new set and the last ``vote_window - 1`` ones moved
  to the present (``m = vote_misses``): right whenever at most ``m`` of them missed on that
  side, so one stray set neither cuts the true state off nor widens the box (laterally on the
  development grid it covers more and is narrower, yet recovers fewer scenarios than
  ``"off"``; see the README);
* they are **disjoint**: at least one of the two sets missed the true state, so the contract has
  detectably failed to conform (the monitor *fires*). The set used is ``P_t``: the car coasts on
  the last set it used, moved through its own motion.

The gap channel's propagation assumes one lead that moves continuously. On roads where other
cars cut in (the lead changes and the gap jumps by tens of metres in one step) a firing would be
a new lead, not a miss: ``check_gap=False`` leaves the gap channel out (the new set is used as it
is, and only the lateral channel can fire).

The monitor's :attr:`ConsistencyMonitor.fallback` mode starts when it fires and lasts until the
sets have agreed for ``hold`` seconds. Given the contract's input domain (``domain=``, the range
of its training inputs, :class:`~percorr.contracts.domain.InputDomain`), it also starts when an
observation leaves that domain (:attr:`ConsistencyMonitor.outside`: the contract's guarantee
says nothing there) and lasts until the observations have been back inside for ``hold``
seconds. In that mode the controller wrapper (:class:`FallbackPolicy`) slows the car to
``fallback_speed`` and adds ``gap_time * v_E`` to the gap it keeps (the lead is reported that
much closer).

Constants and why: ``hold = 1 s`` and ``gap_time = 1 s`` are RSS's response time (the time the
car allows itself to react, also the speed PID's time scale ``1 / k_p``); ``fallback_speed =
9 m/s`` is the lowest set speed at which D was collected (``CollectConfig.min_set_speed``), so in
fallback the car stays at speeds the contract was fitted on. The motion bounds are R's own
assumptions (:class:`~percorr.runtime.motion.MotionBounds`).

A false alarm is a firing while the true state lay in the new set (the contract conformed at
that step; the propagated set had lost it). The evaluation counts them from the log, never the
monitor.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol, TypeVar, cast

import numpy as np

from percorr.contracts.domain import InputDomain
from percorr.contracts.sets import Contract, SampleSet
from percorr.errors import ConfigError
from percorr.runtime.motion import ChassisTracker, MotionBounds, propagate_box
from percorr.types import Y_D_F, BoolArray, FloatArray, IntArray, lead_seen

__all__ = [
    "ConsistencyMonitor",
    "FallbackPolicy",
    "MonitorConfig",
    "MonitoredContract",
    "SpeedMemory",
]

_COLUMNS = ("theta", "d_L", "d_F")
Tighten = Literal["off", "last", "all", "vote"]
TIGHTEN_MODES = ("off", "last", "all", "vote")


@dataclass(frozen=True)
class MonitorConfig:
    """Monitor and fallback settings (module docstring says why these values)."""

    bounds: MotionBounds = field(default_factory=MotionBounds)
    tighten: Tighten = "off"  # lateral channel: what to intersect the new set with on agreement
    tighten_gap: Tighten = "all"  # gap channel: the same (see the module docstring)
    check_gap: bool = True  # False: the gap channel is neither compared nor tightened
    hold: float = 1.0  # [s] fallback lasts until the sets have agreed this long
    fallback_speed: float = 9.0  # [m/s] set speed cap in fallback mode
    gap_time: float = 1.0  # [s] extra gap kept in fallback mode: gap_time * v_E
    vote_window: int = 5  # "vote": the new set and the last vote_window - 1 ones, propagated
    vote_misses: int = 1  # "vote": how many of them may miss the true state on each face
    domain: bool = True  # fall back outside the contract's input domain, when it has one
    adapt: float = 0.0  # > 0: the sets widen after firings by this step (runtime.adaptive)
    adapt_target: float = 0.02  # the firing rate taken as normal by the adaptive inflation

    def __post_init__(self) -> None:
        if self.tighten not in TIGHTEN_MODES or self.tighten_gap not in TIGHTEN_MODES:
            raise ConfigError(f"MonitorConfig.tighten(_gap) must be one of {TIGHTEN_MODES}")
        if not 0 <= self.vote_misses < self.vote_window:
            raise ConfigError("MonitorConfig needs 0 <= vote_misses < vote_window")
        for name in ("hold", "fallback_speed", "gap_time"):
            if not getattr(self, name) >= 0.0:
                raise ConfigError(f"MonitorConfig.{name} must be >= 0")


class ConsistencyMonitor:
    """Propagate, compare, intersect or coast (module docstring); batched over B scenes.

    Per step: :meth:`begin_step` with the odometry speed, :meth:`filter` with the new set
    (returns the set to use), :meth:`end_step` with the applied controls.
    """

    def __init__(
        self, config: MonitorConfig, tracker: ChassisTracker, domain: InputDomain | None = None
    ):
        self.config = config
        self.tracker = tracker
        self.domain = domain
        self.outside = np.zeros(0, dtype=bool)
        self._inside_steps = np.zeros(0, dtype=np.int64)
        self._lo = np.zeros((0, 3))
        self._hi = np.zeros((0, 3))
        self._have = np.zeros(0, dtype=bool)
        self._agree_steps = np.zeros(0, dtype=np.int64)
        self._used_lo = np.zeros((0, 3))
        self._used_hi = np.zeros((0, 3))
        self._new_lo = np.zeros((0, 3))
        self._new_hi = np.zeros((0, 3))
        self._raw_lo = np.zeros((0, 3))
        self._raw_hi = np.zeros((0, 3))
        self._hist_lo = np.zeros((0, 0, 3))  # (window - 1, B, 3): past new sets, propagated
        self._hist_hi = np.zeros((0, 0, 3))
        self._hist_ok = np.zeros((0, 0), dtype=bool)
        self.fired_lateral = np.zeros(0, dtype=bool)
        self.fired_gap = np.zeros(0, dtype=bool)
        self.fallback = np.zeros(0, dtype=bool)
        self._filtered = False  # a set passed through filter since the last end_step

    def reset(self, batch: int) -> None:
        self.tracker.state = np.zeros((0, 6))
        self._lo = np.zeros((batch, 3))
        self._hi = np.zeros((batch, 3))
        self._raw_lo = np.zeros((batch, 3))
        self._raw_hi = np.zeros((batch, 3))
        self._have = np.zeros(batch, dtype=bool)
        # past sets are kept (and moved every step) only when a channel votes
        voting = "vote" in (self.config.tighten, self.config.tighten_gap)
        w = self.config.vote_window - 1 if voting else 0
        self._hist_lo = np.zeros((w, batch, 3))
        self._hist_hi = np.zeros((w, batch, 3))
        self._hist_ok = np.zeros((w, batch), dtype=bool)
        self._agree_steps = np.full(batch, 1 << 30, dtype=np.int64)
        self.fired_lateral = np.zeros(batch, dtype=bool)
        self.fired_gap = np.zeros(batch, dtype=bool)
        self.fallback = np.zeros(batch, dtype=bool)
        self.outside = np.zeros(batch, dtype=bool)
        self._inside_steps = np.full(batch, 1 << 30, dtype=np.int64)
        self._filtered = False

    def select(self, rows: IntArray) -> None:
        """Keep the scenes ``rows`` (in that order); the others leave the batch."""
        b = self._have.shape[0]
        for name in (
            "_lo",
            "_hi",
            "_have",
            "_agree_steps",
            "_used_lo",
            "_used_hi",
            "_new_lo",
            "_new_hi",
            "_raw_lo",
            "_raw_hi",
            "fired_lateral",
            "fired_gap",
            "fallback",
            "outside",
            "_inside_steps",
        ):
            a = getattr(self, name)
            if a.shape[0] == b:
                setattr(self, name, a[rows])
        for name in ("_hist_lo", "_hist_hi", "_hist_ok"):
            a = getattr(self, name)
            if a.ndim > 1 and a.shape[1] == b:
                setattr(self, name, a[:, rows])
        self.tracker.select(rows)

    def check_domain(self, Y: FloatArray) -> None:
        """Mark the observations ``Y (B, D)`` (the contract's inputs) that leave the contract's
        input domain (:attr:`outside`); :meth:`filter` then keeps those scenes in the fallback
        mode until they have been inside for ``hold`` seconds. Without a domain: nothing."""
        if self.domain is None:
            return
        out = self.domain.outside(Y)
        if self._inside_steps.shape[0] != out.shape[0]:
            self.reset(out.shape[0])
        self.outside = out
        self._inside_steps = np.where(out, 0, self._inside_steps + 1)

    @property
    def fired(self) -> BoolArray:
        """``(B,)`` this step's sets were disjoint in some channel."""
        return np.asarray(self.fired_lateral | self.fired_gap)

    def begin_step(self, v_e: FloatArray) -> None:
        """Start (or resync) the chassis tracker on the odometry speed ``v_e (B,)``."""
        v = np.asarray(v_e, dtype=np.float64)
        if self._have.shape[0] != v.shape[0]:
            self.reset(v.shape[0])
        if self.tracker.batch != v.shape[0]:
            self.tracker.reset(v)

    def filter(self, pset: SampleSet) -> SampleSet:
        """The set to use this step, from the new set ``pset`` and the propagated ones."""
        names = tuple(pset.names)
        if names != _COLUMNS:
            raise ConfigError(f"the monitor needs a contract over {_COLUMNS}, got {names}")
        b = len(pset)
        if self._have.shape[0] != b:
            self.reset(b)
        lo, hi = pset.lower.copy(), pset.upper.copy()
        have = self._have
        out_lo, out_hi = lo.copy(), hi.copy()
        fired_by: list[BoolArray] = []
        channels: list[tuple[slice, Tighten]] = [(slice(0, 2), self.config.tighten)]
        if self.config.check_gap:
            channels.append((slice(2, 3), self.config.tighten_gap))
        for cols, mode in channels:
            p_lo, p_hi = self._lo[:, cols], self._hi[:, cols]
            agree = np.all(np.maximum(lo[:, cols], p_lo) <= np.minimum(hi[:, cols], p_hi), axis=1)
            fired = have & ~agree
            fired_by.append(fired)
            if mode == "vote":
                v_lo, v_hi = self._vote(lo, hi, cols)
                out_lo[:, cols], out_hi[:, cols] = v_lo, v_hi
            elif mode != "off":
                q_lo, q_hi = (
                    (p_lo, p_hi)
                    if mode == "all"
                    else (
                        self._raw_lo[:, cols],
                        self._raw_hi[:, cols],
                    )
                )
                t_lo = np.maximum(lo[:, cols], q_lo)
                t_hi = np.minimum(hi[:, cols], q_hi)
                tight = have & np.all(t_lo <= t_hi, axis=1)
                out_lo[:, cols] = np.where(tight[:, None], t_lo, lo[:, cols])
                out_hi[:, cols] = np.where(tight[:, None], t_hi, hi[:, cols])
            out_lo[:, cols] = np.where(fired[:, None], p_lo, out_lo[:, cols])
            out_hi[:, cols] = np.where(fired[:, None], p_hi, out_hi[:, cols])
        if not self.config.check_gap:
            fired_by.append(np.zeros(b, dtype=bool))
        self.fired_lateral, self.fired_gap = fired_by
        fired_any = self.fired
        self._agree_steps = np.where(fired_any, 0, self._agree_steps + 1)
        hold_steps = max(round(self.config.hold / self.tracker.dt), 1)
        self.fallback = np.asarray(self._agree_steps < hold_steps)
        if self.domain is not None:
            self.fallback = self.fallback | (self._inside_steps < hold_steps)
        self._used_lo, self._used_hi = out_lo, out_hi
        self._new_lo, self._new_hi = lo, hi
        self._filtered = True
        samples = np.clip(pset.samples, out_lo[:, None, :], out_hi[:, None, :])
        return SampleSet(
            samples, out_lo, out_hi, pset.names, pset.scale, pset.quantile, pset.calibrated
        )

    def _vote(self, lo: FloatArray, hi: FloatArray, cols: slice) -> tuple[FloatArray, FloatArray]:
        """The consensus box of the new set and the propagated past ones (mode ``"vote"``).

        Each face is the ``(m + 1)``-th tightest of the sets' faces, ``m = vote_misses``: it
        holds the true state whenever at most ``m`` of the sets missed it on that side, so one
        stray set can neither cut the true state off nor widen the box. Rows with too few sets
        so far, or whose consensus is empty, keep the new set.
        """
        m = self.config.vote_misses
        ok = np.concatenate([np.ones((1, lo.shape[0]), dtype=bool), self._hist_ok])[..., None]
        los = np.where(ok, np.concatenate([lo[None, :, cols], self._hist_lo[:, :, cols]]), -np.inf)
        his = np.where(ok, np.concatenate([hi[None, :, cols], self._hist_hi[:, :, cols]]), np.inf)
        v_lo = -np.sort(-los, axis=0)[m]
        v_hi = np.sort(his, axis=0)[m]
        use = (ok[:, :, 0].sum(axis=0) > m) & np.all(v_lo <= v_hi, axis=1)
        return (
            np.where(use[:, None], v_lo, lo[:, cols]),
            np.where(use[:, None], v_hi, hi[:, cols]),
        )

    def end_step(self, controls: FloatArray) -> None:
        """Propagate this step's sets (used and new) through the applied controls ``(B, 3)``,
        then advance the chassis."""
        if not self._filtered:
            raise ConfigError(
                "end_step without a set this step: pass the step's set through filter (or "
                "MonitoredContract.predict_set) between begin_step and end_step"
            )
        self._filtered = False
        dx, dy, dpsi = self.tracker.displacement(controls)
        dt, bounds = self.tracker.dt, self.config.bounds
        self._lo, self._hi = propagate_box(self._used_lo, self._used_hi, dx, dy, dpsi, dt, bounds)
        self._raw_lo, self._raw_hi = propagate_box(
            self._new_lo, self._new_hi, dx, dy, dpsi, dt, bounds
        )
        if self._hist_ok.shape[0]:
            w, b = self._hist_ok.shape
            past_lo = self._hist_lo.reshape(w * b, 3)
            past_hi = self._hist_hi.reshape(w * b, 3)
            past_lo, past_hi = propagate_box(
                past_lo, past_hi, np.tile(dx, w), np.tile(dy, w), np.tile(dpsi, w), dt, bounds
            )
            self._hist_lo = np.concatenate([self._raw_lo[None], past_lo.reshape(w, b, 3)[:-1]])
            self._hist_hi = np.concatenate([self._raw_hi[None], past_hi.reshape(w, b, 3)[:-1]])
            self._hist_ok = np.concatenate([np.ones((1, b), dtype=bool), self._hist_ok[:-1]])
        self._have = np.ones(self._lo.shape[0], dtype=bool)
        self.tracker.advance(controls)


@dataclass
class MonitoredContract:
    """A contract whose sets pass through a :class:`ConsistencyMonitor` (same interface)."""

    contract: Contract
    monitor: ConsistencyMonitor
    last_raw: SampleSet | None = None
    x_names: tuple[str, ...] = ()
    y_names: tuple[str, ...] = ()  # the inner contract's, when it has them

    def __post_init__(self) -> None:
        self.x_names = tuple(self.contract.x_names)
        self.y_names = tuple(getattr(self.contract, "y_names", ()))

    def predict_set(self, Y: FloatArray, *, calibrated: bool = True) -> SampleSet:
        self.last_raw = self.contract.predict_set(Y, calibrated=calibrated)
        self.monitor.check_domain(Y)
        return self.monitor.filter(self.last_raw)


class SpeedMemory(Protocol):
    """A controller memory (a dataclass) with a per-scene set speed ``(B,)`` [m/s]."""

    @property
    def set_speed(self) -> Any: ...


M = TypeVar("M", bound=SpeedMemory)


@dataclass(frozen=True)
class FallbackPolicy:
    """What the controller is told in fallback mode: a lower set speed and a wider gap."""

    config: MonitorConfig

    def set_speed(self, set_speed: FloatArray, fallback: BoolArray) -> FloatArray:
        """``(B,)`` set speeds [m/s] capped at ``fallback_speed`` on the fallback rows."""
        return np.asarray(
            np.where(fallback, np.minimum(set_speed, self.config.fallback_speed), set_speed)
        )

    def memory(self, memory: M, fallback: BoolArray) -> M:
        """``memory`` (a dataclass with ``set_speed``) with the set speed capped at
        ``fallback_speed`` on the fallback rows."""
        if not fallback.any():
            return memory
        cap = self.set_speed(memory.set_speed, fallback)
        return cast(M, dataclasses.replace(cast(Any, memory), set_speed=cap))

    def observation(self, y: FloatArray, v_e: FloatArray, fallback: BoolArray) -> FloatArray:
        """``y (..., B, 3)`` with the lead moved ``gap_time * v_E`` closer on fallback rows that
        see one."""
        if not fallback.any():
            return y
        out = np.array(y, dtype=np.float64, copy=True)
        shift = np.where(fallback, self.config.gap_time * np.maximum(v_e, 0.0), 0.0)
        seen = lead_seen(out)
        out[..., Y_D_F] = np.where(seen, out[..., Y_D_F] - shift, out[..., Y_D_F])
        return out
