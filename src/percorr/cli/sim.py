"""``percorr render`` and ``percorr episode``: look at the world."""

from __future__ import annotations

from pathlib import Path

import typer

from percorr.cli._app import (
    RUN,
    check_corrected_options,
    command,
    contract_option,
    corrector_option,
    fail,
    monitor_option,
    parse_names,
)


@command(panel=RUN)
def render(
    tracks: str = typer.Option("T1,T2,T3", help="Comma-separated track names or TOML paths."),
    weathers: str = typer.Option(
        "W1,W2,W3,W4,W5,W6", help="Comma-separated weather names or TOML paths."
    ),
    out: Path = typer.Option(Path("results/sheet.png"), help="Output PNG."),
    gap: float = typer.Option(25.0, help="Centre-to-centre distance to the lead [m]."),
    seed: int = typer.Option(0, help="Seed of the stochastic weather effects."),
    scale: int = typer.Option(3, min=1, max=8, help="Upscaling factor of each frame."),
    learned: bool = typer.Option(
        False, "--learned", help="Overlay what h detects: lead box, confidence, fitted lanes."
    ),
) -> None:
    """Write a contact sheet of camera frames.

    One row per track, one column per weather, all at the same gap to the lead.
    """
    from percorr.experiment.reproduce import write_contact_sheet

    track_names, weather_names = parse_names(tracks), parse_names(weathers)
    if not track_names or not weather_names:
        fail("need at least one track and one weather")
    if not 5.0 < gap <= 150.0:
        fail(f"--gap must be in (5, 150] m, got {gap}")
    write_contact_sheet(
        track_names, weather_names, out, gap=gap, seed=seed, scale=scale, learned=learned
    )
    typer.echo(f"wrote {out} ({len(track_names) * len(weather_names)} frames)")


@command(panel=RUN)
def episode(
    track: str = typer.Option("T1", help="Track name or TOML path."),
    weather: str = typer.Option("W6", help="Weather name or TOML path."),
    controller: str = typer.Option("C1", help="Controller: C1, C2 or C3."),
    observer: str = typer.Option(
        "perfect",
        help="Observer: perfect (h*), learned (h), filtered (h + lane filter) or corrected "
        "(h corrected, by C_J unless --corrector says otherwise).",
    ),
    contract: str = contract_option(),
    corrector: str = corrector_option(),
    monitor: bool = monitor_option(),
    out: Path = typer.Option(Path("results/episode"), help="Output folder."),
    seed: int = typer.Option(0, help="Seed."),
    fps: float = typer.Option(20.0, min=1.0, max=60.0, help="GIF frame rate."),
    every: int = typer.Option(4, min=1, max=50, help="Keep every n-th frame in the GIF."),
    scale: int = typer.Option(2, min=1, max=6, help="Upscaling factor of the GIF frames."),
) -> None:
    """Drive one scenario: a camera GIF and a top-down plot.

    The GIF shows the camera view with what h detects and, for the corrected observer, the
    predicted set and the corrector's choice beside it. Files are named after the scenario and
    the observer, e.g. T1-W6-C1-perfect.gif or T1-W6-C1-corrected-value-monitor.gif.
    """
    from percorr.experiment.episode import run_episode_files

    check_corrected_options(observer, contract, corrector, monitor)

    result = run_episode_files(
        track=track,
        weather=weather,
        controller=controller,
        observer=observer,
        out=out,
        seed=seed,
        contract=contract or None,
        fps=fps,
        every=every,
        scale=scale,
        progress=True,
        corrector=corrector,
        monitor=monitor,
    )
    typer.echo(result.summary())
