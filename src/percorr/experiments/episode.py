"""One scenario driven end to end, written as a camera GIF and a top-down trajectory plot.

With the corrected observer, each GIF frame also shows a lane-frame inset with the predicted set
and the corrector's choice, and a text overlay with the environment inferred from h's last 6 s of
observations (:mod:`percorr.contracts.environment`) beside the scene's true weather, in red when
the inferred environment is flagged outside the contract's E'.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from percorr.control import ControllerMemory, make_batch_controller
from percorr.experiments.evaluate import ScenarioResult, results_from_log
from percorr.experiments.figures import (
    draw_boxes,
    lane_inset,
    plot_topdown,
    save_gif,
    side_by_side,
)
from percorr.experiments.grid import grid_scenario
from percorr.experiments.observers import make_observer
from percorr.experiments.progress import Progress
from percorr.experiments.runner import EpisodeLog, Observer, run_closed_loop
from percorr.sim.camera import Frame
from percorr.sim.weather import Weather
from percorr.sim.world import World
from percorr.types import FloatArray

__all__ = ["EpisodeFiles", "run_episode_files"]


@dataclass(frozen=True)
class EpisodeFiles:
    gif: Path
    topdown: Path
    result: ScenarioResult

    def summary(self) -> str:
        r = self.result
        ttf = f"{r.time_to_finish:.2f} s" if r.finished else "-"
        return (
            f"{r.scenario} [{r.observer}]: {'finished' if r.finished else r.violation}, "
            f"time to finish {ttf}, "
            f"min gap {r.min_gap:.2f} m, max |d_L| {r.max_abs_d_L:.2f} m\n"
            f"wrote {self.gif} and {self.topdown}"
        )


def _env_overlay(image: Image.Image, rec: dict[str, FloatArray], true: Weather) -> Image.Image:
    """Write the inferred environment of scene 0 (and the true weather) over the image's foot."""
    img = image.copy()
    draw = ImageDraw.Draw(img, "RGBA")
    try:
        font: ImageFont.ImageFont | ImageFont.FreeTypeFont = ImageFont.truetype(
            "DejaVuSans.ttf", 10
        )
    except OSError:
        font = ImageFont.load_default()
    h = 40
    draw.rectangle([0, img.height - h, img.width, img.height], fill=(0, 0, 0, 150))
    mean, lo, hi = rec["env_mean"][0], rec["env_lower"][0], rec["env_upper"][0]
    if np.all(np.isfinite(mean)):
        out = bool(rec["env_outside"][0] > 0.5)
        head = "inferred (6 s of h): " + ("OUTSIDE E'" if out else "in E'")
        colour = (255, 90, 90) if out else (255, 255, 255)
        line = (
            f"fog {mean[0]:.0f} [{lo[0]:.0f}-{hi[0]:.0f}]  rain {mean[1]:.0f} "
            f"[{lo[1]:.0f}-{hi[1]:.0f}]  sun {mean[2]:.0f}°"
        )
    else:
        head, colour, line = "inferred: collecting 6 s of h's observations", (255, 255, 255), ""
    y0 = img.height - h + 2
    draw.text((4, y0), head, fill=colour, font=font)
    draw.text((4, y0 + 12), line, fill=colour, font=font)
    truth = (
        f"true: fog {true.fog_density:.0f}  rain {true.precipitation:.0f}  "
        f"sun {true.sun_altitude_angle:.0f}°"
    )
    draw.text((4, y0 + 24), truth, fill=(200, 200, 200), font=font)
    return img


class _Recorder:
    """Wraps an observer and keeps annotated frames for the GIF."""

    def __init__(self, inner: Observer, every: int, scale: int = 3) -> None:
        self.inner = inner
        self.name = inner.name
        self.every = every
        self.scale = scale
        self.images: list[Image.Image] = []
        self._step = 0

    def reset(self, batch: int) -> None:
        self.inner.reset(batch)
        self._step = 0
        self.images = []

    def observe(self, world: World, need_frame: bool) -> tuple[FloatArray, Frame | None]:
        keep = self._step % self.every == 0
        self._step += 1
        y, frame = self.inner.observe(world, keep or need_frame)
        if keep:
            if frame is None:
                frame = world.render()
            boxes = getattr(self.inner, "last_boxes", None)
            conf = getattr(self.inner, "last_conf", None)
            lanes = getattr(self.inner, "last_lanes", None)
            labels: list[str] = []
            if boxes is not None and conf is not None:
                box = np.asarray(boxes)[0:1]
                labels = [f"car {float(np.asarray(conf)[0]):.2f}"]
            else:
                box = np.full((1, 4), np.nan)
            polylines = list(lanes[0]) if lanes else []
            image = draw_boxes(frame.rgb[0], box, labels, scale=self.scale, lane_points=polylines)
            record = getattr(self.inner, "step_record", None)
            rec = record() if record is not None else {}
            if "env_mean" in rec:  # the recorder shows the true weather; the observer never saw it
                image = _env_overlay(image, rec, world.weathers[0])
            if "set_lower" in rec:  # a corrected observer: add the lane-frame inset
                inset = lane_inset(
                    world.x[0],  # the recorder draws the truth; the observer never saw it
                    rec["y_h"][0],
                    rec["set_lower"][0],
                    rec["set_upper"][0],
                    rec["x_hat"][0],
                    height=image.height,
                )
                image = side_by_side(image, inset)
            self.images.append(image)
        return y, frame

    def after_control(self, u: FloatArray, memory: ControllerMemory, dt: float) -> None:
        hook = getattr(self.inner, "after_control", None)
        if hook is not None:
            hook(u, memory, dt)

    def step_record(self) -> dict[str, FloatArray]:
        record = getattr(self.inner, "step_record", None)
        return record() if record is not None else {}


def run_episode_files(
    track: str,
    weather: str,
    controller: str,
    observer: str,
    out: Path,
    seed: int = 0,
    contract: str | Path | None = None,
    fps: float = 20.0,
    every: int = 4,
    scale: int = 2,
    progress: bool = True,
    environment: bool = True,
) -> EpisodeFiles:
    """Run the grid scenario ``track-weather-controller`` with ``observer``; write the files.

    With the ``corrected`` observer (``contract``: a file or a shipped name), every GIF frame
    also shows a lane-frame inset with the predicted set and the corrector's choice, and (with
    ``environment``) the inferred environment from the shipped estimator.
    """
    from percorr.experiments.corrected import CorrectedObserver

    scenario = grid_scenario(track, weather, controller)
    world = World([scenario])
    ctrl = make_batch_controller([scenario.controller])
    obs = make_observer(observer, contract)
    if environment and isinstance(obs, CorrectedObserver):
        from percorr.contracts.environment import EnvironmentMonitor, load_environment_estimator

        obs.environment = EnvironmentMonitor(load_environment_estimator(), world.dt)
    rec = _Recorder(obs, every=every, scale=scale)
    total = int(np.ceil(scenario.timeout / world.dt))
    with Progress(total, f"episode {scenario.name}", enabled=progress) as bar:
        log: EpisodeLog = run_closed_loop(
            world, ctrl, rec, seed=seed, on_step=lambda i, n: bar.update(i)
        )
    result = results_from_log([scenario], log, observer)[0]
    out.mkdir(parents=True, exist_ok=True)
    stem = f"{scenario.name}-{observer}"
    gif = save_gif(rec.images, out / f"{stem}.gif", fps=fps / every)
    trk = world.tracks[0]
    s = np.linspace(-10.0, trk.length + 60.0, 600)
    centre = np.stack(trk.pose_at(s), axis=-1)
    alive = np.concatenate([[True], log.running[:, 0]])
    ego_xy = log.ego_pose[alive, 0, :2]
    lead_xy = log.lead_pose[alive, 0, :2]
    events = []
    if result.violation in ("collision", "lane_departure"):
        events.append((float(ego_xy[-1, 0]), float(ego_xy[-1, 1]), result.violation))
    status = "finished" if result.finished else result.violation
    title = f"{scenario.name} with the {observer} observer: {status}"
    topdown = plot_topdown(
        centre,
        trk.lane_width,
        ego_xy,
        lead_xy,
        out / f"{stem}-topdown.png",
        title=title,
        events=events,
    )
    return EpisodeFiles(gif=gif, topdown=topdown, result=result)
