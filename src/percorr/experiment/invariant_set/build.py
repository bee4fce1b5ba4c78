"""Computing, checking and writing ``R`` (what ``percorr invariant-set`` runs).

:func:`build_invariant_set` writes ``invariant_set.npz`` (the set, the check results in its
metadata), ``invariant_check.json``, ``invariant_traces.npz`` (grid and closed-loop traces,
boundary traces, the traced gap table) and ``invariant_set.png`` into one folder.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import numpy as np

from percorr.experiment.invariant_set.checks import (
    check_closed_loop,
    check_one_step,
    check_scenarios,
)
from percorr.experiment.invariant_set.compute import compute_invariant_set
from percorr.experiment.invariant_set.config import InvariantConfig, Progress
from percorr.experiment.invariant_set.plots import boundary_traces, plot_invariant_set
from percorr.runtime.invariant import save_invariant_set
from percorr.util.files import to_jsonable, write_json


def build_invariant_set(
    out: str | Path,
    config: InvariantConfig | None = None,
    samples: int = 20_000,
    runs: int = 300,
    seed: int = 0,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Compute ``R``, check it, and write ``out/``: ``invariant_set.npz`` (the set, with the
    check results in its metadata), ``invariant_check.json``, ``invariant_traces.npz`` and
    ``invariant_set.png``. Returns the check results.
    """
    out_dir = Path(out)
    result = compute_invariant_set(config, progress)
    rset = result.invariant_set
    cfg = result.config
    lb, la, ctrls = cfg.lead_brake, cfg.lead_accel, cfg.controllers
    one, _ = check_one_step(
        rset,
        n=samples,
        seed=seed,
        controllers=ctrls,
        lead_brake=lb,
        lead_accel=la,
        progress=progress,
    )
    edges: dict[str, Any] = {}
    nears: tuple[Literal["lateral", "gap"], ...] = ("lateral", "gap")
    for near in nears:
        for extreme in (False, True):
            rep, _ = check_one_step(
                rset,
                n=max(samples // 4, 1),
                seed=seed + 1,
                controllers=ctrls,
                lead_brake=lb,
                lead_accel=la,
                near=near,
                extreme=extreme,
            )
            key = f"edge_{near}" + ("_extreme" if extreme else "")
            edges[key] = {c: r.to_dict() for c, r in rep.items()}
    if progress is not None:
        progress("edge checks", 1, 1)
    loop, loop_arrays = check_closed_loop(
        rset, n=runs, seed=seed, controllers=cfg.controllers, lead_brake=cfg.lead_brake
    )
    if progress is not None:
        progress("closed-loop runs", 1, 1)
    grid, grid_arrays = check_scenarios(rset, seed=seed)
    if progress is not None:
        progress("grid scenarios", 1, 1)
    checks: dict[str, Any] = {
        "one_step": {c: r.to_dict() for c, r in one.items()},
        **edges,
        "closed_loop": loop,
        "grid": grid,
        "seed": seed,
    }
    rset.metadata["check"] = to_jsonable(checks)
    save_invariant_set(rset, out_dir / "invariant_set.npz")
    write_json(
        out_dir / "invariant_check.json",
        {"stats": to_jsonable(result.stats), **rset.metadata["check"]},
        indent=2,
    )
    lon_ve, lon_gap = boundary_traces(rset, lead_brake=result.config.lead_brake)
    k = min(40, runs)
    traces = {
        "grid_x": grid_arrays["x"],
        "grid_alive": grid_arrays["alive"],
        "loop_x": loop_arrays["x_C1"][:, :k],
        "loop_alive": loop_arrays["alive_C1"][:, :k],
        "lon_ve": lon_ve,
        "lon_gap": lon_gap,
        "traced_gap": result.traced_gap,
    }
    with (out_dir / "invariant_traces.npz").open("wb") as fh:
        np.savez_compressed(fh, **traces)  # type: ignore[arg-type]
    plot_invariant_set(rset, out_dir / "invariant_set.png", traces)
    return checks
