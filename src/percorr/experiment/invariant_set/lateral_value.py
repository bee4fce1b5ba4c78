"""Lateral part of ``R``: the worst future lateral value ``V_lat`` by robust dynamic programming.

Every node of the ``(d_L, theta)`` grid [m, rad] is stepped once per sampled disturbance
(controller x track curvature x speed x pedal extreme); ``V_lat`` [m], a
``(d_nodes, theta_nodes)`` table, is the least fixed point of ``V = max(phi, max_w V o F_w)``
read bilinearly between nodes, and ``R_lat = {V_lat <= d_limit}``.
"""

from __future__ import annotations

from typing import Any, Final

import numpy as np
import scipy.sparse as sparse

from percorr.experiment.invariant_set.config import InvariantConfig, Progress
from percorr.experiment.invariant_set.stepper import Pedals, WorldStepper
from percorr.runtime.invariant import multilinear_stencil
from percorr.sim.track import Track, resolve_track
from percorr.types import (
    D_F,
    D_L,
    NO_LEAD_DISTANCE,
    P_E,
    P_F,
    STATE_DIM,
    THETA,
    V_E,
    V_F,
    FloatArray,
)

_OUT_OF_GRID: Final = 1.0e3  # value given to one-step images that leave the lateral grid


def _arc_station(track: Track) -> float:
    """Station [m] in the middle of the track's longest arc (or of the track if it has none)."""
    best, station = -1.0, 0.5 * track.length
    for start, seg in zip(track.segment_starts, track.segments, strict=True):
        if seg.kind == "arc" and seg.length > best:
            best, station = seg.length, float(start + 0.5 * seg.length)
    return station


def _lateral_value(
    cfg: InvariantConfig, stepper: WorldStepper, progress: Progress | None
) -> tuple[FloatArray, dict[str, Any]]:
    """``V_lat`` on the grid by the robust fixed-point iteration, and statistics."""
    ax = cfg.axes()
    dd, tt = np.meshgrid(ax["d"], ax["theta"], indexing="ij")
    nodes = np.stack([dd.ravel(), tt.ravel()], axis=1)
    n = nodes.shape[0]
    speeds = np.asarray(cfg.lateral_speeds, dtype=np.float64)
    tracks = list(cfg.tracks)
    groups = [(c, t, ped) for c in cfg.controllers for t in tracks for ped in cfg.lateral_pedals]
    n_w = len(groups) * speeds.size
    images = np.empty((n, n_w, 2))
    x = np.zeros((speeds.size, n, STATE_DIM))
    x[:, :, V_E] = speeds[:, None]
    x[:, :, V_F] = speeds[:, None]
    x[:, :, THETA] = nodes[None, :, 1]
    x[:, :, D_L] = nodes[None, :, 0]
    x[:, :, D_F] = NO_LEAD_DISTANCE
    for k, (c, t, ped) in enumerate(groups):
        track = resolve_track(t)
        xk = x.copy()
        xk[:, :, P_E] = _arc_station(track)
        xk[:, :, P_F] = xk[:, :, P_E] + xk[:, :, D_F]
        pedals: Pedals = (
            "brake" if ped == "brake" else "throttle" if ped == "throttle" else "controller"
        )
        xn = stepper.step(xk.reshape(-1, STATE_DIM), c, t, pedals=pedals)
        xn = xn.reshape(speeds.size, n, STATE_DIM)
        cols = slice(k * speeds.size, (k + 1) * speeds.size)
        images[:, cols, 0] = xn[:, :, D_L].T
        images[:, cols, 1] = xn[:, :, THETA].T
        if progress is not None:
            progress("lateral one-step images", k + 1, len(groups))
    idx, wgt, inside = multilinear_stencil(images.reshape(-1, 2), (ax["d"], ax["theta"]))
    del images
    m, k = idx.shape
    indptr = np.arange(0, m * k + 1, k, dtype=np.int64)
    interp = sparse.csr_matrix((wgt.ravel(), idx.ravel().astype(np.int32), indptr), shape=(m, n))
    del idx, wgt
    off = ~inside
    phi = np.maximum(np.abs(nodes[:, 0]), np.abs(nodes[:, 1]) * cfg.d_limit / cfg.theta_limit)
    value = phi.copy()
    change = np.inf
    it = 0
    for it in range(1, cfg.dp_max_iter + 1):
        nxt = interp @ value
        nxt[off] = _OUT_OF_GRID
        new = np.maximum(phi, nxt.reshape(n, n_w).max(axis=1))
        change = float(np.max(np.abs(new - value)))
        value = new
        if progress is not None and it % 25 == 0:
            progress("lateral fixed point", it, cfg.dp_max_iter)
        if change < cfg.dp_tol:
            break
    final = interp @ value
    final[off] = _OUT_OF_GRID
    arg = final.reshape(n, n_w).argmax(axis=1)
    active = value <= cfg.d_limit
    counts = np.bincount(arg[active] // speeds.size, minlength=len(groups))
    speed_counts = np.bincount(arg[active] % speeds.size, minlength=speeds.size)
    stats = {
        "lateral_worst_case_by_group": {
            "/".join(g): int(k) for g, k in zip(groups, counts, strict=True)
        },
        "lateral_worst_case_by_speed": {
            f"{v:g}": int(k) for v, k in zip(speeds, speed_counts, strict=True)
        },
        "lateral_disturbances": n_w,
        "lateral_rows": n * n_w,
        "lateral_iterations": it,
        "lateral_last_change": change,
        "lateral_images_off_grid": int(off.sum()),
    }
    return value.reshape(cfg.d_nodes, cfg.theta_nodes), stats
