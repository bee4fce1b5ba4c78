"""``percorr collect``: the data set D of a perception contract, collected in the world."""

from __future__ import annotations

import time
from pathlib import Path

import typer

from percorr.cli._app import DATA, command, fail, parse_names


@command(panel=DATA)
def collect(
    out: Path = typer.Option(..., help="Parquet file to write (e.g. D.parquet)."),
    pairs: int = typer.Option(5000, help="Number of (y, (x, e)) pairs to keep."),
    seed: int = typer.Option(0, help="Seed of the scenes, the excitation and the render noise."),
    weathers: str = typer.Option(
        "", help="Comma-separated presets or weather TOML files (default: CW01..CW20)."
    ),
    tracks: str = typer.Option("T1,T2,T3", help="Comma-separated tracks (names or TOML files)."),
    draw_weathers: int = typer.Option(
        0,
        help="Also draw this many weathers at random in the contract presets' range (at least "
        "0.15 from every test weather); their TOML files go to OUT's folder, <stem>_scenes/.",
    ),
    draw_tracks: int = typer.Option(
        0, help="Also draw this many tracks (bends of radius 90 m to 1 km, S-curves), as files."
    ),
    reach: float = typer.Option(
        1.0, help="Drawn weathers' share of the presets' fog and rain range (0-1]."
    ),
    duration: float = typer.Option(12.5, help="Length of every episode [s] (default as for D)."),
    progress: bool = typer.Option(True, help="Show a progress bar on stderr."),
    lane_filter: bool = typer.Option(
        False,
        "--lane-filter",
        help="Pass h's outputs through the lane filter; D's y columns become "
        "yf_theta, yf_d_L, y_d_F, yf_sd_d_L, yf_noise_d_L.",
    ),
    confidence: bool = typer.Option(
        True,
        "--confidence/--no-confidence",
        help="Also log what h knows about each frame as y columns: c_lane_mass, "
        "c_lane_points, c_lane_both, c_lane_residual, c_det_conf, c_img_brightness, "
        "c_img_contrast, c_img_edges, c_lead_frames, c_lead_last (the default contract reads "
        "them; --no-confidence: y alone, as the bnn and paper_bnn contracts read).",
    ),
) -> None:
    """Collect the data set D of a contract (Parquet).

    Drives with h* and a safe controller while h runs on every frame, and keeps pairs of h's
    output y and the true state and environment (x, e).
    """
    from percorr.experiment.collect import (
        CollectConfig,
        check_writable,
        collect_run,
        draw_scene_files,
        error_table,
        write_collection,
    )
    from percorr.sim.weather import CONTRACT_WEATHERS

    if pairs <= 0:
        fail(f"--pairs must be a positive number, got {pairs}")
    path = check_writable(out)
    chosen_w = parse_names(weathers) or list(CONTRACT_WEATHERS)
    chosen_t = parse_names(tracks)
    if not chosen_t:
        fail("--tracks must name at least one track")
    if draw_weathers < 0 or draw_tracks < 0:
        fail("--draw-weathers and --draw-tracks must be >= 0")
    if not 0.0 < reach <= 1.0:
        fail(f"--reach must be in (0, 1], got {reach}")
    if draw_weathers or draw_tracks:
        folder = path.parent / f"{path.stem}_scenes"
        dw, dt = draw_scene_files(folder, draw_weathers, draw_tracks, seed, reach=reach)
        chosen_w += dw
        chosen_t += dt
        typer.echo(f"drew {len(dw)} weathers and {len(dt)} tracks into {folder}")
    config = CollectConfig(duration=duration)
    t0 = time.perf_counter()
    run = collect_run(
        pairs,
        chosen_w,
        chosen_t,
        seed=seed,
        progress=progress,
        config=config,
        lane_filter=lane_filter,
        confidence=confidence,
    )
    elapsed = time.perf_counter() - t0
    write_collection(run, path)
    info = run.dataset.info
    cov = info["coverage"]
    typer.echo(
        f"{len(run.dataset)} pairs from {info['scenes']} scenes x {info['steps_per_scene']} steps "
        f"in {elapsed:.1f} s ({len(run.dataset) / elapsed:.0f} pairs/s); "
        f"unsafe episodes: {info['unsafe_episodes']}"
    )
    typer.echo(
        f"true d_L [{cov['d_L_min']:.2f}, {cov['d_L_max']:.2f}] m, "
        f"theta [{cov['theta_min']:.3f}, {cov['theta_max']:.3f}] rad, "
        f"d_F < 15 m: {cov['share_d_F_below_15']:.1%}, no lead in view: {cov['share_no_lead']:.1%}"
    )
    typer.echo("h against h*(x), mean absolute error per weather:")
    typer.echo(error_table(run.errors()))
    typer.echo(f"wrote {path}")
