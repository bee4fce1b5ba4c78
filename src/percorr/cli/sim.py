"""``percorr render`` and ``percorr episode``: look at the world."""

from __future__ import annotations

from pathlib import Path

import typer

from percorr.cli._app import app, fail, parse_names


def _demo_station(track_length: float) -> float:
    """Where the contact sheet places the ego: inside the curve of the built-in tracks."""
    return 0.45 * track_length


@app.command()
def render(
    tracks: str = typer.Option("T1,T2,T3", help="Comma-separated track names or TOML paths."),
    weathers: str = typer.Option(
        "W1,W2,W3,W4,W5,W6", help="Comma-separated weather names or TOML paths."
    ),
    out: Path = typer.Option(Path("results/sheet.png"), help="Output PNG."),
    gap: float = typer.Option(25.0, help="Centre-to-centre distance to the lead [m]."),
    seed: int = typer.Option(0, help="Seed of the stochastic weather effects."),
    scale: int = typer.Option(3, min=1, max=8, help="Upscaling factor of each frame."),
) -> None:
    """Write a contact sheet of camera frames: one row per track, one column per weather."""
    from percorr.experiments.figures import contact_sheet
    from percorr.sim.scenario import Scenario
    from percorr.sim.track import resolve_track
    from percorr.sim.world import World

    track_names, weather_names = parse_names(tracks), parse_names(weathers)
    if not track_names or not weather_names:
        fail("need at least one track and one weather")
    if not 5.0 < gap <= 150.0:
        fail(f"--gap must be in (5, 150] m, got {gap}")
    scenarios = []
    for t in track_names:
        trk = resolve_track(t)
        for w in weather_names:
            scenarios.append(
                Scenario(
                    name=f"{t}-{w}",
                    track=t,
                    weather=w,
                    ego_start=_demo_station(trk.length),
                    gap=gap,
                )
            )
    world = World(scenarios)
    world.reset(seed)
    frame = world.render()
    nw = len(weather_names)
    grid = [[frame.rgb[r * nw + c] for c in range(nw)] for r in range(len(track_names))]
    sheet = contact_sheet(
        grid,
        [Path(t).stem for t in track_names],
        [Path(w).stem for w in weather_names],
        scale=scale,
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(out)
    typer.echo(
        f"wrote {out} ({len(scenarios)} frames, {frame.rgb.shape[2]}x{frame.rgb.shape[1]} px each)"
    )


@app.command()
def episode(
    track: str = typer.Option("T1", help="Track name or TOML path."),
    weather: str = typer.Option("W6", help="Weather name or TOML path."),
    controller: str = typer.Option("C1", help="Controller: C1, C2 or C3."),
    observer: str = typer.Option("perfect", help="Observer: perfect (h*) or learned (h)."),
    out: Path = typer.Option(Path("results/episode"), help="Output folder."),
    seed: int = typer.Option(0, help="Seed."),
    fps: float = typer.Option(20.0, min=1.0, max=60.0, help="GIF frame rate."),
    every: int = typer.Option(2, min=1, max=50, help="Keep every n-th frame in the GIF."),
) -> None:
    """Drive one scenario, write a GIF of the camera view and a top-down trajectory plot."""
    from percorr.experiments.episode import run_episode_files

    if observer not in ("perfect", "learned", "corrected"):
        fail(f"unknown observer {observer!r}; known: perfect, learned, corrected")
    result = run_episode_files(
        track=track,
        weather=weather,
        controller=controller,
        observer=observer,
        out=out,
        seed=seed,
        fps=fps,
        every=every,
        progress=True,
    )
    typer.echo(result.summary())
