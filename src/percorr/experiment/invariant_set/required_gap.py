"""Longitudinal part of ``R``: the required bumper gap ``g(v_E, v_F)`` [m].

:func:`f_traces` simulates longitudinal traces of ``F`` under the extreme disturbance (the lead
braking to a stop, the PID integral at ``+I_max``, the station excess); the traces from a ladder
of start gaps give the traced ``(v_e_nodes, v_f_nodes)`` table, which is then raised until it is
closed under one step and monotone (non-decreasing in ``v_E``, non-increasing in ``v_F``).
"""

from __future__ import annotations

from typing import Any, Final

import numpy as np

from percorr.control import ControllerMemory, make_controller
from percorr.errors import ConfigError
from percorr.experiment.invariant_set.config import InvariantConfig, Progress
from percorr.experiment.invariant_set.stepper import WorldStepper
from percorr.perception.perfect import perfect_observer
from percorr.runtime.invariant import interpolate_grid
from percorr.sim.scenario import Scenario
from percorr.sim.vehicle import MODEL3, VehicleParams
from percorr.sim.world import DT, World
from percorr.types import (
    D_F,
    LANE_WIDTH,
    MAX_CURVATURE,
    P_E,
    P_F,
    STATE_DIM,
    V_E,
    V_F,
    FloatArray,
    lead_seen,
)

# InvariantConfig().station_excess for the built-in tracks (radius 150 m): 1.18 %.
_STATION_RATE_EXCESS: Final = 1.0 / (1.0 - 0.5 * LANE_WIDTH * MAX_CURVATURE) - 1.0
_CLOSURE_TOL: Final = 1e-5  # [m] largest deficit left by the one-step closure of the gap table
_CLOSURE_MAX_ITER: Final = 500


def f_traces(
    v_e: FloatArray,
    v_f: FloatArray,
    gap: FloatArray,
    steps: int,
    *,
    lead_brake: float,
    integral: float,
    station_excess: float = _STATION_RATE_EXCESS,
    vehicle: VehicleParams = MODEL3,
    dt: float = DT,
    controller: str = "C1",
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Longitudinal traces of ``F`` on a straight under the extreme disturbance.

    Rows start at speeds ``v_e``, ``v_f`` (N,) [m/s] and bumper gap ``gap`` (N,) [m]; the lead
    brakes at ``lead_brake`` to a stop, the controller's memory is completed at every step with
    the PID integral ``integral`` and the ego's station advances ``1 + station_excess`` times its
    travel. Returns ``(v_E, v_F, gap)``, each ``(steps + 1, N)``; the straight is long enough
    for the traces (a row the world sees collide is frozen there, and fails anyway).
    """
    n = len(v_e)
    world = World([Scenario(name="invariant", track="T3")] * n, vehicle=vehicle, dt=dt)
    world.reset(0)
    ctrl = make_controller(controller)
    p = ctrl.params
    ego = np.zeros((n, 6))
    ego[:, 3] = v_e
    world.ego = ego
    lead_s = np.asarray(gap, dtype=np.float64) + vehicle.length
    lead_v = np.asarray(v_f, dtype=np.float64).copy()
    trace_ve = [np.asarray(v_e, dtype=np.float64)]
    trace_vf = [lead_v.copy()]
    trace_gap = [np.asarray(gap, dtype=np.float64)]
    s_ego = np.zeros(n)
    v = trace_ve[0].copy()
    i_row = np.full(n, integral)
    for _ in range(steps):
        x = np.zeros((n, STATE_DIM))
        x[:, P_E], x[:, P_F], x[:, V_E], x[:, V_F] = s_ego, lead_s, v, lead_v
        x[:, D_F] = lead_s - s_ego
        y = perfect_observer(x)
        seen = lead_seen(y)
        mem = ControllerMemory(
            set_speed=np.full(n, p.set_speed),
            curvature=np.zeros(n),
            prev_theta=np.zeros(n),
            prev_delta=np.zeros(n),
            speed_integral=i_row,
            prev_speed=v,
            prev_d_f=np.where(seen, x[:, D_F] - (lead_v - v) * dt, 0.0),
            lead_speed=np.where(seen, lead_v, v),
            lead_age=np.where(seen, 5, 0).astype(np.int64),
            steps=np.full(n, 5, dtype=np.int64),
        )
        u, _ = ctrl.act(y, v, mem, dt)
        world.lead_s, world.lead_v = lead_s, lead_v
        world.step(u)
        xn = world.x
        # the ego's station advances (1 + station_excess) times its travel: move the chassis on
        s_ego = s_ego + (xn[:, P_E] - s_ego) * (1.0 + station_excess)
        world.ego[:, 0] = s_ego
        v = xn[:, V_E]
        v1 = np.maximum(lead_v - lead_brake * dt, 0.0)
        lead_s = lead_s + 0.5 * (lead_v + v1) * dt
        lead_v = v1
        trace_ve.append(v.copy())
        trace_vf.append(lead_v.copy())
        trace_gap.append(lead_s - s_ego - vehicle.length)
    return np.stack(trace_ve), np.stack(trace_vf), np.stack(trace_gap)


def _required_gap(
    cfg: InvariantConfig, stepper: WorldStepper, progress: Progress | None
) -> tuple[FloatArray, FloatArray, dict[str, Any]]:
    """Required gap table: traced boundary, then closed under one-step consistency."""
    ax = cfg.axes()
    grid_e, grid_f = np.meshgrid(ax["v_e"], ax["v_f"], indexing="ij")
    ve, vf = grid_e.ravel(), grid_f.ravel()
    pairs = ve.size
    steps = round(cfg.horizon / DT)
    lo = np.full(pairs, 0.0)
    hi = np.full(pairs, cfg.gap_search_max)
    stats: dict[str, Any] = {"longitudinal_pairs": pairs, "longitudinal_steps": steps}
    params = make_controller(cfg.controllers[0]).params
    full_brake = min(params.max_brake_decel, stepper.vehicle.max_brake_decel)
    excess = cfg.station_excess
    non_monotone = 0
    unsettled = 0
    final_speed = 0.0
    for r in range(cfg.gap_rounds):
        ladder = np.linspace(0.0, 1.0, cfg.gap_ladder)
        gaps = lo[:, None] + (hi - lo)[:, None] * ladder[None, :]
        tv, tf, tg = f_traces(
            np.repeat(ve, cfg.gap_ladder),
            np.repeat(vf, cfg.gap_ladder),
            gaps.ravel(),
            steps,
            lead_brake=cfg.lead_brake,
            integral=params.pid.integral_limit,
            station_excess=excess,
            vehicle=stepper.vehicle,
            controller=cfg.controllers[0],
        )
        # a trace counts when its gap stays >= min_gap and it ends with the lead at rest and an
        # ego that full braking stops at least min_gap short of it (the RSS response brakes
        # at least that hard once it is needed; the station excess lengthens the stop)
        stop = (1.0 + excess) * tv[-1] ** 2 / (2.0 * full_brake)
        settled = (tf[-1] <= 0.0) & (tg[-1] - cfg.min_gap >= stop)
        kept = tg.min(axis=0) >= cfg.min_gap
        unsettled += int(np.sum(kept & ~settled))
        ok = (kept & settled).reshape(pairs, cfg.gap_ladder)
        if r == 0 and not ok[:, -1].all():
            bad = np.flatnonzero(~ok[:, -1])
            raise ConfigError(
                f"no start gap up to gap_search_max={cfg.gap_search_max} m keeps the ego safe at "
                f"v_E={ve[bad[0]]}, v_F={vf[bad[0]]} m/s; raise gap_search_max or lower v_e_max"
            )
        non_monotone += int(np.sum(np.any(np.diff(ok.astype(np.int8), axis=1) < 0, axis=1)))
        # smallest ladder gap from which every larger ladder gap is safe
        last_bad = np.where(~ok, np.arange(cfg.gap_ladder)[None, :], -1).max(axis=1)
        first_ok = np.minimum(last_bad + 1, cfg.gap_ladder - 1)
        new_hi = gaps[np.arange(pairs), first_ok]
        new_lo = np.where(first_ok > 0, gaps[np.arange(pairs), np.maximum(first_ok - 1, 0)], new_hi)
        lo, hi = new_lo, new_hi
        ok_rows = ok.ravel()
        final_speed = max(final_speed, float(tv[-1][ok_rows].max(initial=0.0)))
        if progress is not None:
            progress("longitudinal traces", r + 1, cfg.gap_rounds)
    traced = hi.reshape(cfg.v_e_nodes, cfg.v_f_nodes)
    table, closure = _close_gap_table(traced, cfg, stepper)
    stats.update(
        {
            "longitudinal_non_monotone_pairs": non_monotone,
            "longitudinal_unsettled_traces": unsettled,
            "longitudinal_max_final_speed_safe": final_speed,
            "gap_resolution": float(np.max(hi - lo)),
            **closure,
        }
    )
    return table, traced, stats


def _close_gap_table(
    traced: FloatArray, cfg: InvariantConfig, stepper: WorldStepper
) -> tuple[FloatArray, dict[str, Any]]:
    """Raise the traced table until every node's one-step image lies in the interpolated set.

    The node ``(v_E, v_F)`` on its boundary ``gap = g`` is stepped once under the extreme
    disturbance (lead braking at ``lead_brake``, integral ``+I_max``, station excess); where
    its image falls below the bilinear boundary at the image speeds, ``g`` is raised by twice
    the deficit (the node's own weight in the image's stencil is about one half). The table is
    kept non-decreasing in ``v_E`` and non-increasing in ``v_F`` (both only raise it). Iterated
    to a fixed point; returns the table and statistics.
    """
    ax = cfg.axes()
    grid_e, grid_f = np.meshgrid(ax["v_e"], ax["v_f"], indexing="ij")
    ve, vf = grid_e.ravel(), grid_f.ravel()
    i_max = make_controller(cfg.controllers[0]).params.pid.integral_limit
    w = stepper.vehicle.length
    table = _monotone(traced.copy())
    deficit_max = np.inf
    it = 0
    for it in range(1, _CLOSURE_MAX_ITER + 1):  # noqa: B007 (the count is reported)
        x = np.zeros((ve.size, STATE_DIM))
        x[:, P_E] = 100.0
        x[:, V_E], x[:, V_F] = ve, vf
        x[:, D_F] = table.ravel() + w
        x[:, P_F] = x[:, P_E] + x[:, D_F]
        xn = stepper.step(
            x,
            cfg.controllers[0],
            "T3",
            lead_accel=-cfg.lead_brake,
            integral=i_max,
            v_f_max=cfg.v_f_max,
        )
        gap_next = xn[:, D_F] - w - cfg.station_excess * (xn[:, P_E] - x[:, P_E])
        need, _ = interpolate_grid(table, (ax["v_e"], ax["v_f"]), xn[:, [V_E, V_F]])
        deficit = np.maximum(need - gap_next, 0.0)
        deficit_max = float(deficit.max())
        if deficit_max < _CLOSURE_TOL:
            break
        table = _monotone(table + 2.0 * deficit.reshape(table.shape))
    return table, {
        "closure_iterations": it,
        "closure_residual": deficit_max,
        "closure_max_raise": float(np.max(table - traced)),
    }


def _monotone(table: FloatArray) -> FloatArray:
    """Least table above ``table`` non-decreasing along axis 0 and non-increasing along 1."""
    out = np.maximum.accumulate(table, axis=0)
    return np.asarray(np.maximum.accumulate(out[:, ::-1], axis=1)[:, ::-1])
