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
  step of the world's own vehicle model (:class:`~percorr.runtime.motion.ChassisTracker`,
  :func:`~percorr.runtime.motion.lane_step`) for the lane curvature at both ends of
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

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from percorr.contracts.sets import SampleSet
from percorr.errors import ConfigError
from percorr.runtime.invariant import GridInvariantSet
from percorr.runtime.motion import ChassisTracker, MotionBounds, lane_step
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

__all__ = ["RobustCandidates", "RobustChoice", "RobustConfig", "RobustCorrector", "lateral_table"]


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


@dataclass(frozen=True, eq=False)
class RobustCandidates:
    """The candidate observations of one step (:meth:`RobustCorrector.candidates`).

    Attributes:
        observations: ``(K, B, 3)`` what the controller is asked about: rows ``0 .. G-1`` the
            lateral lattice (``G = lattice**2``), row ``G`` the nominal observation, row
            ``G + 1`` the nominal with the worst gap.
        theta, d_l: ``(B, G)`` the lattice states; in_lat: ``(B, G)`` those inside ``R_lat``.
        worst_gap: ``(B,)`` [m] the box's smallest gap inside ``R_long``; gap_ok: ``(B,)``
            whether it lies in the box.
        nominal: ``(B, 3)`` the nominal observation.
    """

    observations: FloatArray
    theta: FloatArray
    d_l: FloatArray
    in_lat: BoolArray
    worst_gap: FloatArray
    gap_ok: BoolArray
    nominal: FloatArray


@dataclass(frozen=True, eq=False)
class RobustChoice:
    """What :meth:`RobustCorrector.decide` chose for B scenes.

    Attributes:
        controls: ``(B, 3)`` throttle, brake, steer to apply.
        y_hat: ``(B, 3)`` the choice as an observation (the lattice state whose command was
            taken, the worst gap when its pedals were taken, else the nominal observation).
        safe_lateral, safe_gap: ``(B,)`` no steering command, or no pedal command, kept every
            candidate in ``R``: the safe action was taken; safe_action: either of them.
    """

    controls: FloatArray
    y_hat: FloatArray
    safe_lateral: BoolArray
    safe_gap: BoolArray

    @property
    def safe_action(self) -> BoolArray:
        return np.asarray(self.safe_lateral | self.safe_gap)


class RobustCorrector:
    """The robust choice (module docstring) for B scenes, in two calls per step:
    :meth:`candidates` says which observations to ask the controller about, the caller runs
    its controller on every one of them, and :meth:`decide` picks the controls.

    Args:
        invariant_set: the grid ``R``.
        tracker: the chassis tracker of the car (advanced by its owner after each step; here
            only queried).
        config: lattice, motion bounds and nominal command.
    """

    def __init__(
        self,
        invariant_set: GridInvariantSet,
        tracker: ChassisTracker,
        config: RobustConfig = RobustConfig(),
    ) -> None:
        self.invariant_set = invariant_set
        self.tracker = tracker
        self.config = config
        self._table = lateral_table(invariant_set)

    @property
    def nominal_index(self) -> int:
        """Row of the nominal observation in :attr:`RobustCandidates.observations`."""
        return self.config.lattice**2

    @property
    def n_candidates(self) -> int:
        """``K``: candidate observations per scene (lattice, nominal, worst gap)."""
        return self.config.lattice**2 + 2

    def candidates(
        self,
        pset: SampleSet,
        y: FloatArray,
        v_e: FloatArray,
        v_f: FloatArray,
        nominal: FloatArray | None = None,
    ) -> RobustCandidates:
        """The step's candidate observations.

        Args:
            pset: the set ``M^-1(y)`` over ``theta, d_L, d_F`` (B scenes).
            y: ``(B, 3)`` h's observation.
            v_e: ``(B,)`` [m/s] odometry.
            v_f: ``(B,)`` [m/s] the controller's lead-speed estimate.
            nominal: ``(B, 3)`` the paper's corrected observation ``h*(C_J(M^-1(y)))``, needed
                by ``nominal="paper"`` and ``"paper_lateral"``.
        """
        if tuple(pset.names) != ("theta", "d_L", "d_F"):
            raise ConfigError(f"robust needs a set over theta, d_L, d_F, got {pset.names}")
        if self.config.nominal in ("paper", "paper_lateral") and nominal is None:
            raise ConfigError(
                f"nominal={self.config.nominal!r} needs the paper's corrected observation"
            )
        y = np.asarray(y, dtype=np.float64)
        v_e = np.asarray(v_e, dtype=np.float64)
        v_f = np.asarray(v_f, dtype=np.float64)
        b = y.shape[0]
        g = self.config.lattice
        lo, hi = pset.lower, pset.upper  # (B, 3): theta, d_L, d_F
        empty = np.any(lo > hi, axis=1)
        hi = np.where(empty[:, None], lo, hi)
        if self.config.nominal == "paper":
            assert nominal is not None
            y_nom = np.asarray(nominal, dtype=np.float64).copy()
        elif self.config.nominal == "centre":
            centre = 0.5 * (lo + hi)
            centre[:, Y_D_F] = np.where(
                hi[:, Y_D_F] >= NO_LEAD_DISTANCE, y[:, Y_D_F], centre[:, Y_D_F]
            )
            y_nom = _encode_range(np.clip(centre, lo, hi))
        elif self.config.nominal == "paper_lateral":
            assert nominal is not None
            y_nom = _encode_range(np.clip(y, lo, hi))
            y_nom[:, [Y_THETA, Y_D_L]] = np.asarray(nominal, dtype=np.float64)[:, [Y_THETA, Y_D_L]]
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
        k = self.n_candidates
        obs = np.empty((k, b, 3))
        obs[:] = y_nom[None]
        obs[: g * g, :, Y_THETA] = th.T
        obs[: g * g, :, Y_D_L] = dl.T
        obs[k - 1, :, Y_D_F] = np.where(gap_ok, worst_gap, y_nom[:, Y_D_F])
        obs[k - 1] = _encode_range(obs[k - 1])
        return RobustCandidates(obs, th, dl, in_lat, worst_gap, gap_ok, y_nom)

    def decide(
        self,
        cands: RobustCandidates,
        observations: FloatArray,
        controls: FloatArray,
        v_e: FloatArray,
        v_f: FloatArray,
    ) -> RobustChoice:
        """Pick the controls from the controller's answers.

        Args:
            cands: this step's :meth:`candidates`.
            observations: ``(K, B, 3)`` the observations the controller actually saw (the
                candidates, or a fallback policy's version of them).
            controls: ``(K, B, 3)`` the controller's command on each of them.
            v_e: ``(B,)`` [m/s] as given to :meth:`candidates`; not read here: each candidate
                step is replayed from the tracker's state, which holds the ego's speed.
            v_f: ``(B,)`` [m/s] as given to :meth:`candidates`.
        """
        v_f = np.asarray(v_f, dtype=np.float64)
        g = self.config.lattice
        k = self.n_candidates
        u_all = np.asarray(controls, dtype=np.float64)
        b = u_all.shape[1]
        if u_all.shape != (k, b, 3) or np.shape(observations) != (k, b, 3):
            raise ConfigError(
                f"controls and observations must be ({k}, B, 3), got {u_all.shape} and "
                f"{np.shape(observations)}"
            )
        dt = self.tracker.dt
        th, dl, worst_gap = cands.theta, cands.d_l, cands.worst_gap
        nominal = u_all[g * g]
        # longitudinal: nominal pedals, the controller's on the worst gap, full brake
        pedals = np.stack([nominal[:, :2], u_all[k - 1, :, :2], np.tile([0.0, 1.0], (b, 1))], 1)
        ped_ok = self._gap_feasible(pedals, nominal[:, STEER], worst_gap, v_f, dt)
        feasible_ped = cands.gap_ok & ped_ok.any(axis=1)
        ped_pick = np.where(feasible_ped, np.argmax(ped_ok, axis=1), 2)
        safe_gap = ~feasible_ped
        chosen_pedals = pedals[np.arange(b), ped_pick]
        # lateral: candidate steers = lattice controls + nominal
        steers = np.concatenate(
            [u_all[: g * g, :, STEER].T, nominal[:, STEER, None]], axis=1
        )  # (B, S)
        margin = self._lateral_margins(steers, chosen_pedals, th, dl, cands.in_lat)  # (B, S)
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
        # what the choice amounts to as an observation
        y_nom = cands.nominal
        y_hat = y_nom.copy()
        lat_pick = np.minimum(pick, g * g - 1)
        from_lattice = pick < g * g
        y_hat[:, Y_THETA] = np.where(from_lattice, th[np.arange(b), lat_pick], y_nom[:, Y_THETA])
        y_hat[:, Y_D_L] = np.where(from_lattice, dl[np.arange(b), lat_pick], y_nom[:, Y_D_L])
        y_hat[:, Y_D_F] = np.where(
            ped_pick == 1, np.asarray(observations)[k - 1, :, Y_D_F], y_nom[:, Y_D_F]
        )
        return RobustChoice(u, y_hat, np.asarray(safe_lat), np.asarray(safe_gap))

    def _gap_feasible(
        self,
        pedals: FloatArray,
        steer: FloatArray,
        gap: FloatArray,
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
        b, p, _ = controls.shape
        s = np.repeat(self.tracker.state, p, axis=0)
        nxt = self.tracker.model.step(s, controls.reshape(-1, 3))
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
