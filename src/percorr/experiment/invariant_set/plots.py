"""Figure of ``R``: its projections with traces.

:func:`boundary_traces` gives longitudinal traces ``(T + 1, K)`` of ``F`` from the boundary of
``R_long``; :func:`plot_invariant_set` draws ``R_lat`` in ``(d_L, theta)``, ``R_long`` as bumper
gap [m] over ``v_E`` [m/s] and the required gap table, and writes a PNG.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from percorr.control import make_controller
from percorr.experiment.invariant_set.required_gap import f_traces
from percorr.runtime.invariant import GridInvariantSet
from percorr.sim.world import DT
from percorr.types import D_F, D_L, LANE_WIDTH, THETA, V_E, FloatArray


def boundary_traces(
    invariant_set: GridInvariantSet,
    speeds: Sequence[tuple[float, float]] = ((24.0, 0.0), (20.0, 8.0), (16.0, 16.0), (12.0, 4.0)),
    seconds: float = 6.0,
    lead_brake: float = 8.0,
) -> tuple[FloatArray, FloatArray]:
    """Longitudinal traces of ``F`` from the boundary of ``R_long`` under the extreme lead.

    Starts at ``(v_E, v_F)`` pairs on the required gap; returns ``(v_E, gap)``, each
    ``(T + 1, K)``.
    """
    ve = np.array([a for a, _ in speeds], dtype=np.float64)
    vf = np.array([b for _, b in speeds], dtype=np.float64)
    gap = invariant_set.required_gap(ve, vf)
    i_max = make_controller("C1").params.pid.integral_limit
    tv, _, tg = f_traces(ve, vf, gap, round(seconds / DT), lead_brake=lead_brake, integral=i_max)
    return tv, tg


def plot_invariant_set(
    invariant_set: GridInvariantSet,
    path: str | Path,
    traces: dict[str, np.ndarray] | None = None,
) -> Path:
    """Projection figure of ``R`` with saved traces; returns the PNG path.

    Panels: ``R_lat`` in ``(d_L, theta)``; ``R_long`` as bumper gap over ``v_E`` for a few
    ``v_F``; the required gap over ``(v_F, v_E)``. ``traces`` may hold ``grid_x``/``grid_alive``
    (the 54 grid runs), ``loop_x``/``loop_alive`` (closed-loop runs from states in ``R``) and
    ``lon_ve``/``lon_gap`` (:func:`boundary_traces`).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    traces = traces or {}
    r = invariant_set
    fig, axes = plt.subplots(1, 3, figsize=(17, 5.4))
    ax = axes[0]
    val = np.where(r.lateral_value <= r.lateral_level, r.lateral_value, np.nan)
    cs = ax.contourf(r.d_axis, r.theta_axis, val.T, levels=12, cmap="Blues_r", alpha=0.9)
    fig.colorbar(cs, ax=ax, label="worst future lateral value $V_{lat}$ [m]")
    ax.contour(r.d_axis, r.theta_axis, r.lateral_value.T, levels=[r.lateral_level], colors="k")
    for key, colour, width in (("loop", "tab:orange", 0.7), ("grid", "tab:red", 0.9)):
        if f"{key}_x" in traces:
            xs, alive = traces[f"{key}_x"], traces[f"{key}_alive"].astype(bool)
            for b in range(xs.shape[1]):
                m = alive[:, b]
                ax.plot(xs[m, b, D_L], xs[m, b, THETA], color=colour, lw=width, alpha=0.7)
                if key == "loop":
                    ax.plot(xs[0, b, D_L], xs[0, b, THETA], "o", color=colour, ms=2.5)
    for side in (-0.5 * LANE_WIDTH, 0.5 * LANE_WIDTH):
        ax.axvline(side, color="gray", ls="--", lw=0.8)
    ax.set_xlim(-0.5 * LANE_WIDTH - 0.15, 0.5 * LANE_WIDTH + 0.15)
    ax.set_xlabel("$d_L$ [m] (dashed: lane edges)")
    ax.set_ylabel(r"$\theta$ [rad]")
    ax.set_title(
        "$R_{lat}$ (black: boundary). Orange: closed-loop runs from states in R;\n"
        "red: the 54 grid runs under h*",
        fontsize=9,
    )
    ax = axes[1]
    ve = np.linspace(0.0, r.v_e_axis[-1], 241)
    colours = ("tab:red", "tab:orange", "tab:green", "tab:blue")
    for vf, colour in zip((0.0, 8.0, 16.0, 24.0), colours, strict=True):
        if vf <= r.v_f_axis[-1]:
            need = r.required_gap(ve, np.full_like(ve, vf))
            ax.plot(ve, need, color=colour, label=f"boundary at $v_F$ = {vf:g} m/s")
    if "lon_ve" in traces:
        tv, tg = traces["lon_ve"], traces["lon_gap"]
        for k in range(tv.shape[1]):
            ax.plot(tv[:, k], tg[:, k], color="black", lw=0.9, ls=":")
        ax.plot([], [], color="black", ls=":", label="F from the boundary, lead braking 8 m/s$^2$")
    if "grid_x" in traces:
        xs, alive = traces["grid_x"], traces["grid_alive"].astype(bool)
        pts = xs[alive]
        ax.scatter(
            pts[:, V_E],
            pts[:, D_F] - r.vehicle_length,
            s=1,
            c="tab:purple",
            alpha=0.25,
            label="54 grid runs (any $v_F$)",
        )
    ax.set_xlabel("$v_E$ [m/s]")
    ax.set_ylabel("bumper gap $d_F - W$ [m]")
    ax.set_ylim(0.0, 60.0)
    ax.legend(fontsize=7, loc="upper left")
    ax.set_title("$R_{long}$: states above the curve of their $v_F$", fontsize=9)
    ax = axes[2]
    im = ax.pcolormesh(
        r.v_f_axis,
        r.v_e_axis,
        r.required_gap_table + r.gap_margin,
        shading="nearest",
        cmap="viridis",
    )
    fig.colorbar(im, ax=ax, label="required bumper gap g [m]")
    ax.set_xlabel("$v_F$ [m/s]")
    ax.set_ylabel("$v_E$ [m/s]")
    ax.set_title("$R_{long}$: required gap over the two speeds", fontsize=9)
    check = r.metadata.get("check", {}).get("one_step", {})
    if check:
        text = ", ".join(f"{c} {v['share'] * 100:.2f}%" for c, v in check.items())
        n = next(iter(check.values()))["samples"]
        fig.suptitle(f"One-step invariance on {n} fresh states uniform in R: {text}", fontsize=10)
    fig.tight_layout()
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p
