"""The experiment's figures, drawn from saved traces and results (never from a live run).

* :func:`plot_set_over_time` (the paper's Figure 3): for one corrected scenario, ``d_F`` and
  ``d_L`` over time: the true value, h's observation and the predicted set as a shaded band,
  with the corrector's choice ``x_hat``.
* :func:`plot_steering` (the paper's Figure 4): the steering command over time with ``h*`` and
  with the corrected observer, for one scenario.
* :func:`plot_safety_grid`: Table I as a picture, one coloured cell per scenario and observer.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from percorr.experiment.tables import Comparison
from percorr.experiment.traces import Trace
from percorr.types import D_F, D_L, LANE_WIDTH, SENSOR_RANGE, STEER, Y_D_F, Y_D_L

__all__ = ["plot_safety_grid", "plot_set_over_time", "plot_steering"]


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_set_over_time(trace: Trace, scenario: str, out: str | Path, title: str = "") -> Path:
    """Figure 3: truth, h's ``y`` and the predicted set over time for ``d_F`` and ``d_L``."""
    i = trace.index(scenario)
    n = trace.steps(scenario)
    t = trace.time(scenario)
    x = trace.x[:n, i]
    ex = trace.extras
    y_h, lo, hi = ex["y_h"][:n, i], ex["set_lower"][:n, i], ex["set_upper"][:n, i]
    x_hat = ex["x_hat"][:n, i]
    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(8.0, 6.0), sharex=True)
    panels = (
        (axes[0], D_F, Y_D_F, "d_F [m] (centre to centre)"),
        (axes[1], D_L, Y_D_L, "d_L [m] (left positive)"),
    )
    for ax, col, ycol, label in panels:
        band_lo, band_hi = lo[:, col], hi[:, col]
        ax.fill_between(t, band_lo, band_hi, color="tab:blue", alpha=0.25, lw=0, label="M^-1(y)")
        ax.plot(t, x[:, col], color="tab:red", lw=1.6, label="true (h*)")
        obs = y_h[:, ycol]
        seen = obs < SENSOR_RANGE * 5 if ycol == Y_D_F else np.ones(n, dtype=bool)
        ax.plot(t[seen], obs[seen], ".", color="tab:green", ms=3.0, label="h")
        ax.plot(t, x_hat[:, col], ".", color="tab:blue", ms=1.5, label="x_hat (C_J)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    if (~(y_h[:, Y_D_F] < SENSOR_RANGE * 5)).any():
        missed = t[~(y_h[:, Y_D_F] < SENSOR_RANGE * 5)]
        axes[0].plot(missed, np.full(missed.shape, 2.0), "|", color="tab:green", ms=6)
        axes[0].text(t[-1], 2.0, " h: no lead", va="center", fontsize=7, color="tab:green")
    top = np.nanmax(np.minimum(np.r_[x[:, D_F], hi[:, D_F]], 1.2 * SENSOR_RANGE))
    axes[0].set_ylim(0.0, max(top * 1.05, 10.0))
    for side in (-1, 1):
        axes[1].axhline(side * LANE_WIDTH / 2, color="k", lw=0.8, ls="--")
    axes[1].set_ylim(-LANE_WIDTH, LANE_WIDTH)
    axes[1].set_xlabel("time [s]")
    axes[0].legend(loc="upper right", fontsize=8, ncol=4)
    fig.suptitle(title or f"{scenario}: predicted set over time")
    fig.tight_layout()
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_steering(
    traces: Sequence[tuple[str, Trace]], scenario: str, out: str | Path, title: str = ""
) -> Path:
    """Figure 4: the steering command of ``scenario`` over time, one line per labelled trace."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8.0, 3.2))
    for label, tr in traces:
        i = tr.index(scenario)
        n = tr.steps(scenario)
        ax.plot(tr.time(scenario), tr.u[:n, i, STEER], lw=1.0, label=label)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("steer [-1, 1] (negative = left)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title or f"{scenario}: steering")
    fig.tight_layout()
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_safety_grid(rows: Sequence[Comparison], out: str | Path, title: str = "") -> Path:
    """Table I as coloured cells: green = finished safely, red = unsafe, grey = timeout."""
    tracks = list(dict.fromkeys(c.perfect.track for c in rows))
    cells = list(dict.fromkeys((c.perfect.weather, c.perfect.controller) for c in rows))
    kinds = ("h*", "h", "M^-1")
    by = {(c.perfect.track, c.perfect.weather, c.perfect.controller): c for c in rows}
    img = np.full((len(cells), len(tracks) * 3, 3), 1.0)
    colour = {"ok": (0.30, 0.69, 0.31), "bad": (0.84, 0.19, 0.15), "time": (0.6, 0.6, 0.6)}
    for r, (w, ctrl) in enumerate(cells):
        for ti, t in enumerate(tracks):
            c = by.get((t, w, ctrl))
            if c is None:
                continue
            for k, res in enumerate((c.perfect, c.learned, c.corrected)):
                key = "ok" if res.safe and res.finished else ("time" if res.safe else "bad")
                img[r, ti * 3 + k] = colour[key]
    plt = _plt()
    fig, ax = plt.subplots(figsize=(1.0 + 0.55 * img.shape[1], 0.8 + 0.28 * len(cells)))
    ax.imshow(img, aspect="auto", interpolation="nearest")
    ax.set_xticks(range(img.shape[1]), [f"{t}\n{k}" for t in tracks for k in kinds], fontsize=7)
    ax.set_yticks(range(len(cells)), [f"{w} {c}" for w, c in cells], fontsize=7)
    for ti in range(1, len(tracks)):
        ax.axvline(ti * 3 - 0.5, color="k", lw=1.5)
    for r in range(1, len(cells)):
        if cells[r][0] != cells[r - 1][0]:
            ax.axhline(r - 0.5, color="k", lw=1.0)
    ax.set_title(title or "safe (green) / unsafe (red) per scenario", fontsize=9)
    fig.tight_layout()
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
