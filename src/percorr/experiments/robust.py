"""``robust``: choose the control itself, so that every candidate of ``M^-1(y) ∩ R`` stays in R.

The paper's corrector picks one state and trusts Definition 2 to carry the control over to the
true state. ``robust`` needs no such property: it tries candidate controls and keeps one whose
one-step image of **every** candidate state of the set (inside ``R``) lies in ``R``, the one
closest to the nominal command. If the contract conforms, the true state is among the states
checked (up to the lattice, below), so the chosen control keeps it in ``R``.

Per step and scene, with the set's box over ``(theta, d_L, d_F)``:

* **nominal command**: by default the controller on h's observation projected onto the box
  (h's ``y`` itself when it lies in the set: the correction then changes nothing unless it
  must); ``nominal="centre"``: on the box's centre (the contract's own estimate);
  ``nominal="paper"``: on the paper's corrected observation ``h*(C_J(M^-1(y)))``, which makes
  ``robust`` a one-step safety filter around the paper's corrector; ``nominal="paper_lateral"``:
  the paper's corrected ``theta, d_L`` with h's gap projected onto the box (on R the paper's
  ``J`` is decided by its ``d_L`` term, so its ``d_F`` is whatever the chosen sample carried;
  the pedals are checked against the worst gap below in any case);
* **longitudinal** (pedals): ``R_long`` and the gap's one-step map are monotone in ``d_F``, so
  the box's smallest gap inside ``R_long`` is the worst candidate for every pedal command. The
  pedal candidates, in order of preference, are the nominal ones, the controller's on the worst
  gap, and full brake; the first that keeps the worst gap in ``R_long`` after one step (lead
  braking at 8 m/s^2, ego advancing its largest station rate) is used;
* **lateral** (steering): the candidate states are a ``lattice x lattice`` grid over the box's
  ``(theta, d_L)`` face, those inside ``R_lat``; the candidate steering commands are the
  controller's on each of them and the nominal one. Each command moves each state through one
  step of the world's own vehicle model (:class:`~percorr.experiments.motion.ChassisTracker`,
  :func:`~percorr.experiments.motion.lane_step`) for the lane curvature at both ends of
  ``[-kappa_max, kappa_max]``; a command is feasible if all images lie in ``R_lat``. The
  feasible command closest to the nominal steering is used.

Safe action (flagged in :attr:`RobustController.safe_action`): when no steering command is
feasible, the one whose worst image has the largest lateral margin (a max-min choice); when no
pedal command keeps the worst gap in ``R_long``, full brake.

What is guaranteed: with a conforming contract and no flagged step, the true state stays in
``R`` up to two approximations, both checked in tests: ``R_lat`` is tested on the lattice, not
on the whole face (the table is bilinear, so a lattice finer than the table's cells would make it
exact), and the chassis is the replayed one. ``v_F`` is the controller's own estimate (the
contract does not cover it). Definition 2 is not needed.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from percorr.contracts import GridInvariantSet, SampleSet
from percorr.control import BatchController, ControllerMemory, make_batch_controller, select_memory
from percorr.errors import ConfigError
from percorr.experiments.motion import ChassisTracker, MotionBounds, lane_step
from percorr.types import (
    BRAKE,
    NO_LEAD_DISTANCE,
    SENSOR_RANGE,
    STEER,
    THROTTLE,
    Y_D_F,
    Y_D_L,
    Y_THETA,
    BoolArray,
    FloatArray,
)

__all__ = ["RobustConfig", "RobustController", "lateral_table"]


NOMINALS = ("observation", "centre", "paper", "paper_lateral")


@dataclass(frozen=True)
class RobustConfig:
    """Settings of the robust choice."""

    lattice: int = 5  # grid points per lateral column of the set's box (lattice**2 states)
    bounds: MotionBounds = field(default_factory=MotionBounds)
    # see the module docstring
    nominal: Literal["observation", "centre", "paper", "paper_lateral"] = "observation"

    def __post_init__(self) -> None:
        if self.lattice < 2:
            raise ConfigError(f"RobustConfig.lattice must be >= 2, got {self.lattice}")
        if self.nominal not in NOMINALS:
            raise ConfigError(
                f"RobustConfig.nominal must be one of {NOMINALS}, got {self.nominal!r}"
            )


def lateral_table(invariant_set: GridInvariantSet) -> tuple[FloatArray, float, float, float, float]:
    """``(table, d0, hd, t0, ht)``: R's lateral table and its axes' origins and steps."""
    d, t = invariant_set.d_axis, invariant_set.theta_axis
    return (
        invariant_set.lateral_value,
        float(d[0]),
        float(d[1] - d[0]),
        float(t[0]),
        float(t[1] - t[0]),
    )


def _encode_range(y: FloatArray) -> FloatArray:
    """Observations with ``d_F`` in state units (after clipping into a set) encoded as ``h*``
    reports them: beyond the sensor range the lead is "not seen"."""
    out = np.array(y, dtype=np.float64, copy=True)
    out[..., Y_D_F] = np.where(out[..., Y_D_F] > SENSOR_RANGE, NO_LEAD_DISTANCE, out[..., Y_D_F])
    return out


def _lateral_value(
    table: tuple[FloatArray, float, float, float, float], d: FloatArray, theta: FloatArray
) -> FloatArray:
    """Bilinear ``V_lat(d, theta)`` (``inf`` off the grid): the reading of
    :meth:`GridInvariantSet.lateral`, written out for speed."""
    tab, d0, hd, t0, ht = table
    nd, nt = tab.shape
    rd = (d - d0) / hd
    rt = (theta - t0) / ht
    inside = (rd >= -1e-9) & (rd <= nd - 1 + 1e-9) & (rt >= -1e-9) & (rt <= nt - 1 + 1e-9)
    i = np.clip(np.floor(rd), 0, nd - 2).astype(np.int64)
    j = np.clip(np.floor(rt), 0, nt - 2).astype(np.int64)
    fd = np.clip(rd - i, 0.0, 1.0)
    ft = np.clip(rt - j, 0.0, 1.0)
    flat = tab.ravel()
    base = i * nt + j
    v = (1.0 - fd) * ((1.0 - ft) * flat[base] + ft * flat[base + 1]) + fd * (
        (1.0 - ft) * flat[base + nt] + ft * flat[base + nt + 1]
    )
    return np.where(inside, v, np.inf)


class RobustController:
    """A controller wrapper applying the robust choice (module docstring).

    Args:
        base: the scenes' controllers (C1-C3 by row).
        invariant_set: the grid ``R``.
        tracker: the chassis tracker shared with the observer (advanced by the observer after
            each step; here only queried).
        config: lattice and motion bounds.

    Before each :meth:`act` the observer hands over the step's set with :meth:`prepare`.
    """

    def __init__(
        self,
        base: BatchController,
        invariant_set: GridInvariantSet,
        tracker: ChassisTracker,
        config: RobustConfig = RobustConfig(),
    ) -> None:
        self.base = base
        self.invariant_set = invariant_set
        self.tracker = tracker
        self.config = config
        self._table = lateral_table(invariant_set)
        g = config.lattice
        self._k = g * g + 2  # lattice states, the nominal and the worst-gap observation
        self._tiled = make_batch_controller(list(base.names) * self._k)
        self._max_steer = float(next(iter(base.controllers.values())).params.max_steer)  # type: ignore[attr-defined]
        self._set: SampleSet | None = None
        self._v_f: FloatArray | None = None
        self._nominal: FloatArray | None = None
        self.safe_action = np.zeros(0, dtype=bool)
        self.safe_lateral = np.zeros(0, dtype=bool)
        self.safe_gap = np.zeros(0, dtype=bool)
        self.y_hat = np.zeros((0, 3))
        self.fallback_rows: BoolArray | None = None
        self.policy: object | None = None

    @property
    def names(self) -> tuple[str, ...]:
        return self.base.names

    def init_memory(
        self, batch: int, set_speed: float | FloatArray | None = None
    ) -> ControllerMemory:
        return self.base.init_memory(batch, set_speed)

    def prepare(
        self, pset: SampleSet, lead_speed: FloatArray, nominal: FloatArray | None = None
    ) -> None:
        """The step's set ``M^-1(y)`` (over ``theta, d_L, d_F``), the lead-speed estimate and,
        for ``nominal="paper"`` and ``"paper_lateral"``, the paper's corrected observation
        ``h*(C_J(M^-1(y)))``."""
        if tuple(pset.names) != ("theta", "d_L", "d_F"):
            raise ConfigError(f"robust needs a set over theta, d_L, d_F, got {pset.names}")
        if self.config.nominal in ("paper", "paper_lateral") and nominal is None:
            raise ConfigError(
                f"nominal={self.config.nominal!r} needs the paper's corrected observation"
            )
        self._set = pset
        self._v_f = np.asarray(lead_speed, dtype=np.float64)
        self._nominal = None if nominal is None else np.asarray(nominal, dtype=np.float64)

    # ------------------------------------------------------------------ the choice
    def act(
        self, y: FloatArray, v_e: FloatArray, memory: ControllerMemory, dt: float
    ) -> tuple[FloatArray, ControllerMemory]:
        """Controls ``(B, 3)`` and the new memory (the nominal call's, steering as applied)."""
        if self._set is None or self._v_f is None:
            raise ConfigError("RobustController.prepare() must be called before act()")
        pset, v_f = self._set, self._v_f
        y = np.asarray(y, dtype=np.float64)
        v_e = np.asarray(v_e, dtype=np.float64)
        b = y.shape[0]
        g = self.config.lattice
        lo, hi = pset.lower, pset.upper  # (B, 3): theta, d_L, d_F
        empty = np.any(lo > hi, axis=1)
        hi = np.where(empty[:, None], lo, hi)
        if self.config.nominal == "paper":
            assert self._nominal is not None
            y_nom = self._nominal.copy()
        elif self.config.nominal == "centre":
            centre = 0.5 * (lo + hi)
            centre[:, Y_D_F] = np.where(
                hi[:, Y_D_F] >= NO_LEAD_DISTANCE, y[:, Y_D_F], centre[:, Y_D_F]
            )
            y_nom = _encode_range(np.clip(centre, lo, hi))
        elif self.config.nominal == "paper_lateral":
            assert self._nominal is not None
            y_nom = _encode_range(np.clip(y, lo, hi))
            y_nom[:, [Y_THETA, Y_D_L]] = self._nominal[:, [Y_THETA, Y_D_L]]
        else:
            y_nom = _encode_range(np.clip(y, lo, hi))
        # lateral lattice over the box face
        t = np.linspace(0.0, 1.0, g)
        th = (lo[:, 0, None] + t * (hi - lo)[:, 0, None]).repeat(g, axis=1)  # (B, G)
        dl = np.tile(lo[:, 1, None] + t * (hi - lo)[:, 1, None], (1, g))
        in_lat = _lateral_value(self._table, dl, th) <= self.invariant_set.lateral_level
        # worst gap inside R_long
        inv = self.invariant_set
        need = inv.vehicle_length + inv.required_gap(v_e, v_f)
        worst_gap = np.maximum(lo[:, 2], need)
        gap_ok = (worst_gap <= hi[:, 2]) & ~empty
        # controller on every candidate observation, in one tiled call
        k = self._k
        obs = np.empty((k, b, 3))
        obs[:] = y_nom[None]
        obs[: g * g, :, Y_THETA] = th.T
        obs[: g * g, :, Y_D_L] = dl.T
        obs[k - 1, :, Y_D_F] = np.where(gap_ok, worst_gap, y_nom[:, Y_D_F])
        obs[k - 1] = _encode_range(obs[k - 1])
        mem = memory
        policy = self.policy
        if policy is not None and self.fallback_rows is not None:
            mem = policy.memory(memory, self.fallback_rows)  # type: ignore[attr-defined]
            obs = policy.observation(obs, v_e[None, :], self.fallback_rows[None, :])  # type: ignore[attr-defined]
        rows = np.tile(np.arange(b), k)
        u_all, mem_all = self._tiled.act(
            obs.reshape(k * b, 3), np.tile(v_e, k), select_memory(mem, rows), dt
        )
        u_all = u_all.reshape(k, b, 3)
        nominal = u_all[g * g]
        # longitudinal: nominal pedals, the controller's on the worst gap, full brake
        pedals = np.stack([nominal[:, :2], u_all[k - 1, :, :2], np.tile([0.0, 1.0], (b, 1))], 1)
        ped_ok = self._gap_feasible(pedals, nominal[:, STEER], worst_gap, v_e, v_f, dt)
        feasible_ped = gap_ok & ped_ok.any(axis=1)
        ped_pick = np.where(feasible_ped, np.argmax(ped_ok, axis=1), 2)
        safe_gap = ~feasible_ped
        chosen_pedals = pedals[np.arange(b), ped_pick]
        # lateral: candidate steers = lattice controls + nominal
        steers = np.concatenate(
            [u_all[: g * g, :, STEER].T, nominal[:, STEER, None]], axis=1
        )  # (B, S)
        margin = self._lateral_margins(steers, chosen_pedals, th, dl, in_lat)  # (B, S)
        feasible = margin >= 0.0
        dist = np.abs(steers - nominal[:, STEER, None])
        any_feasible = feasible.any(axis=1)
        pick = np.where(
            any_feasible, np.where(feasible, dist, np.inf).argmin(axis=1), margin.argmax(axis=1)
        )
        safe_lat = ~any_feasible
        steer = steers[np.arange(b), pick]
        u = np.empty((b, 3))
        u[:, THROTTLE] = chosen_pedals[:, 0]
        u[:, BRAKE] = chosen_pedals[:, 1]
        u[:, STEER] = steer
        # the nominal call's memory, with the steering actually applied
        nominal_rows = np.arange(g * g * b, (g * g + 1) * b)
        new_mem = select_memory(mem_all, nominal_rows)
        new_mem = dataclasses.replace(
            new_mem, prev_delta=-steer * self._max_steer, set_speed=memory.set_speed
        )
        # record what the choice amounts to as an observation
        y_hat = y_nom.copy()
        lat_pick = np.minimum(pick, g * g - 1)
        from_lattice = pick < g * g
        y_hat[:, Y_THETA] = np.where(from_lattice, th[np.arange(b), lat_pick], y_nom[:, Y_THETA])
        y_hat[:, Y_D_L] = np.where(from_lattice, dl[np.arange(b), lat_pick], y_nom[:, Y_D_L])
        y_hat[:, Y_D_F] = np.where(ped_pick == 1, obs[k - 1, :, Y_D_F], y_nom[:, Y_D_F])
        self.y_hat = y_hat
        self.safe_lateral = np.asarray(safe_lat)
        self.safe_gap = np.asarray(safe_gap)
        self.safe_action = np.asarray(self.safe_lateral | self.safe_gap)
        return u, new_mem

    def _gap_feasible(
        self,
        pedals: FloatArray,
        steer: FloatArray,
        gap: FloatArray,
        v_e: FloatArray,
        v_f: FloatArray,
        dt: float,
    ) -> BoolArray:
        """``(B, P)``: whether each pedal pair ``(B, P, 2)`` keeps the gap ``gap`` in ``R_long``."""
        b, p, _ = pedals.shape
        u = np.empty((b, p, 3))
        u[..., :2] = pedals
        u[..., 2] = steer[:, None]
        bounds = self.config.bounds
        dx, dy, _ = self.tracker.displacement(u)
        v_next = self._speed_after(u)
        advance = (np.abs(dx) + np.abs(dy)) * bounds.station_factor
        v_f1 = np.maximum(v_f - bounds.lead_brake * dt, 0.0)
        lead = 0.5 * (v_f + v_f1) * dt
        gap1 = gap[:, None] + lead[:, None] - advance
        inv = self.invariant_set
        need = inv.vehicle_length + inv.required_gap(v_next.ravel(), np.repeat(v_f1, p)).reshape(
            b, p
        )
        return np.asarray(gap1 >= need)

    def _speed_after(self, controls: FloatArray) -> FloatArray:
        """Ego speed after one step for candidate controls ``(B, P, 3)``."""
        from percorr.sim.vehicle import step

        b, p, _ = controls.shape
        s = np.repeat(self.tracker.state, p, axis=0)
        nxt = step(s, controls.reshape(-1, 3), self.tracker.vehicle, self.tracker.dt)
        return np.asarray(np.hypot(nxt[:, 3], nxt[:, 4]).reshape(b, p))

    def _lateral_margins(
        self,
        steers: FloatArray,
        pedals: FloatArray,
        theta: FloatArray,
        d_l: FloatArray,
        valid: BoolArray,
    ) -> FloatArray:
        """``(B, S)``: the smallest lateral margin ``d_lim - V_lat`` over the valid lattice
        states' one-step images, for each candidate steering (``+inf`` when none is valid)."""
        b, s = steers.shape
        u = np.empty((b, s, 3))
        u[..., :2] = pedals[:, None, :]
        u[..., 2] = steers
        dx, dy, dpsi = self.tracker.displacement(u)  # (B, S)
        worst = np.full((b, s), np.inf)
        kap = self.config.bounds.kappa_max
        for kappa in (-kap, kap):
            th1, d1 = lane_step(
                theta[:, None, :],
                d_l[:, None, :],
                dx[..., None],
                dy[..., None],
                dpsi[..., None],
                kappa,
            )  # (B, S, G)
            m = self.invariant_set.lateral_level - _lateral_value(self._table, d1, th1)
            m = np.where(valid[:, None, :], m, np.inf)
            worst = np.minimum(worst, m.min(axis=2))
        return worst
