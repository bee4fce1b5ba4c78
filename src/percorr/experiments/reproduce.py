"""The main job: every experiment that percorr can run on built-in defaults, in order."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from percorr.experiments.episode import run_episode_files
from percorr.experiments.evaluate import evaluate_batch, safety_table, write_results_csv
from percorr.experiments.figures import contact_sheet, draw_boxes
from percorr.experiments.grid import GRID_TRACKS, GRID_WEATHERS, scenario_grid
from percorr.experiments.observers import make_observer
from percorr.sim.scenario import Scenario
from percorr.sim.track import resolve_track
from percorr.sim.world import World

__all__ = ["reproduce", "write_contact_sheet"]


def write_contact_sheet(
    tracks: list[str],
    weathers: list[str],
    out: Path,
    gap: float = 25.0,
    seed: int = 0,
    scale: int = 3,
    learned: bool = False,
) -> Path:
    """One frame per (track, weather) with the ego inside the curve and the lead ``gap`` ahead.

    With ``learned``, each frame shows what h makes of it: the detected box with its confidence
    and the fitted lane boundaries (the paper's Figure 1).
    """
    scenarios = []
    for t in tracks:
        station = 0.45 * resolve_track(t).length
        for w in weathers:
            scenarios.append(
                Scenario(name=f"{t}-{w}", track=t, weather=w, ego_start=station, gap=gap)
            )
    world = World(scenarios)
    world.reset(seed)
    if learned:
        from percorr.perception import LearnedObserver, load_perception

        obs = LearnedObserver(load_perception())
        obs.reset(world.batch)
        _, frame = obs.observe(world, True)
        assert frame is not None
        boxes = obs.last_boxes
        conf = obs.last_conf
        lanes = obs.last_lanes
        tiles = [
            np.asarray(
                draw_boxes(
                    frame.rgb[i],
                    boxes[i : i + 1],
                    [f"car {conf[i]:.2f}"],
                    scale=scale,
                    lane_points=lanes[i],
                )
            )
            for i in range(world.batch)
        ]
        scale = 1
    else:
        frame = world.render()
        tiles = list(frame.rgb)
    n = len(weathers)
    grid = [[tiles[r * n + c] for c in range(n)] for r in range(len(tracks))]
    sheet = contact_sheet(
        grid, [Path(t).stem for t in tracks], [Path(w).stem for w in weathers], scale=scale
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(out)
    return out


def _evaluate_grid(observer: str, out: Path, seed: int) -> Iterator[str]:
    rows = evaluate_batch(scenario_grid(), make_observer(observer), seed=seed)
    path = write_results_csv(rows, out / "evaluate" / observer / "results.csv")
    yield f"== 54 scenarios with the {observer} observer"
    yield safety_table(rows)
    yield f"wrote {path}"


def _perception_report(out: Path, seed: int) -> Iterator[str]:
    from percorr.experiments.perception_report import write_report
    from percorr.perception import load_perception
    from percorr.sim.weather import TEST_WEATHERS, TRAIN_WEATHERS

    rows, files = write_report(
        load_perception(), [*TEST_WEATHERS, *TRAIN_WEATHERS], out / "perception", seed=seed
    )
    yield "== accuracy of h (recall within 50 m, false-positive rate, d_F / d_L / theta MAE)"
    for r in rows:
        if str(r["weather"]).startswith("W"):
            yield (
                f"{r['weather']!s:5s} recall {float(r['recall_le50']):.3f}"
                f"  FP {float(r['fp_rate']):.3f}  d_F {float(r['dF_mae']):.2f} m"
                f"  d_L {float(r['dL_mae']):.3f} m  theta {float(r['theta_mae_deg']):.2f} deg"
            )
    yield f"wrote {files[0]} and {len(files) - 2} figures"


def _invariant_set(out: Path, seed: int) -> Iterator[str]:
    from percorr.experiments.invariant import build_invariant_set

    checks = build_invariant_set(out / "invariant", seed=seed)
    shares = ", ".join(f"{c} {100 * r['share']:.2f}%" for c, r in checks["one_step"].items())
    yield f"== invariant set R: next state inside R from fresh states in R: {shares}"
    yield f"wrote {out / 'invariant' / 'invariant_set.png'}"


def reproduce(
    out: Path, seed: int = 0, learned: bool = True, invariant: bool = True
) -> Iterator[str]:
    """Run the stages and yield report lines as they finish."""
    out.mkdir(parents=True, exist_ok=True)
    sheet = write_contact_sheet(
        list(GRID_TRACKS), list(GRID_WEATHERS), out / "sheet.png", seed=seed
    )
    yield f"wrote {sheet}"
    ep = run_episode_files("T1", "W3", "C1", "perfect", out / "episode", seed=seed)
    yield ep.summary()
    yield from _evaluate_grid("perfect", out, seed)
    if invariant:
        yield from _invariant_set(out, seed)
    if learned:
        yield from _perception_report(out, seed)
        sheet_h = write_contact_sheet(
            list(GRID_TRACKS),
            list(GRID_WEATHERS),
            out / "sheet_learned.png",
            seed=seed,
            learned=True,
        )
        yield f"wrote {sheet_h}"
        yield from _evaluate_grid("learned", out, seed)
        fig1 = run_episode_files("T1", "W2", "C1", "learned", out / "episode", seed=seed)
        yield fig1.summary()
