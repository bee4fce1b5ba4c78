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

from percorr.control import ControllerMemory
from percorr.experiment.evaluate import ScenarioResult, results_from_log
from percorr.experiment.figures import (
    draw_boxes,
    lane_inset,
    plot_topdown,
    save_gif,
    side_by_side,
)
from percorr.experiment.grid import grid_scenario
from percorr.experiment.observers import make_loop
from percorr.experiment.runner import EpisodeLog, Observer, run_closed_loop
from percorr.sim.camera import Frame
from percorr.sim.weather import Weather
from percorr.sim.world import World, WorldView
from percorr.types import FloatArray, IntArray
from percorr.util.progress import Progress

__all__ = ["EpisodeFiles", "Recorder", "run_episode_files", "write_episode_files"]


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


def _env_overlay(
    image: Image.Image, rec: dict[str, FloatArray], true: Weather, i: int = 0
) -> Image.Image:
    """Write the inferred environment of scene ``i`` (and the true weather) over the image's
    foot."""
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
    mean, lo, hi = rec["env_mean"][i], rec["env_lower"][i], rec["env_upper"][i]
    if np.all(np.isfinite(mean)):
        out = bool(rec["env_outside"][i] > 0.5)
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


class Recorder:
    """Wraps an observer and keeps annotated frames of one scene (``scene``) for a GIF.

    Every ``every``-th step while that scene runs, the frame is drawn with h's detections and
    lanes and, for a corrected observer, the lane-frame inset of its set and choice. The other
    scenes of the batch run on unrecorded, so one scene of a batched evaluation can be filmed.
    (The robust corrector chooses only when the controller acts: its inset is drawn then.)
    """

    def __init__(self, inner: Observer, every: int, scale: int = 3, scene: int = 0) -> None:
        self.inner = inner
        self.name = inner.name
        self.every = every
        self.scale = scale
        self.scene = scene
        self.images: list[Image.Image] = []
        self._step = 0
        self._pending: tuple[Image.Image, FloatArray, int] | None = None  # frame, truth, row

    def reset(self, batch: int) -> None:
        self.inner.reset(batch)
        self._step = 0
        self.images = []
        self._pending = None

    def select(self, rows: IntArray) -> None:
        """Keep the scenes ``rows`` of the current ones (the filmed one may leave)."""
        select = getattr(self.inner, "select", None)
        if select is not None:
            select(rows)

    def observe(
        self, world: World | WorldView, need_frame: bool
    ) -> tuple[FloatArray, Frame | None]:
        # the filmed scene's place among the scenes still running (a view of the world)
        if isinstance(world, WorldView):
            here = np.flatnonzero(world.rows == self.scene).tolist()
        else:
            here = [] if bool(world.done[self.scene]) else [self.scene]
        keep = self._step % self.every == 0 and bool(here)
        self._step += 1
        y, frame = self.inner.observe(world, keep or need_frame)
        if keep:
            self._draw(world, frame, int(here[0]))
        return y, frame

    def _draw(self, world: World | WorldView, frame: Frame | None, i: int) -> None:
        """Keep the frame of the filmed scene, at row ``i`` of this step."""
        if frame is None:
            frame = world.render()
        boxes = getattr(self.inner, "last_boxes", None)
        conf = getattr(self.inner, "last_conf", None)
        lanes = getattr(self.inner, "last_lanes", None)
        labels: list[str] = []
        if boxes is not None and conf is not None:
            box = np.asarray(boxes)[i : i + 1]
            labels = [f"car {float(np.asarray(conf)[i]):.2f}"]
        else:
            box = np.full((1, 4), np.nan)
        polylines = list(lanes[i]) if lanes else []
        image = draw_boxes(frame.rgb[i], box, labels, scale=self.scale, lane_points=polylines)
        record = getattr(self.inner, "step_record", None)
        rec = record() if record is not None else {}
        if "env_mean" in rec:  # the recorder shows the true weather; the observer never saw it
            image = _env_overlay(image, rec, world.weathers[i], i)
        if "set_lower" in rec and "x_hat" not in rec:  # chosen after the controller acts
            self._pending = (image, world.x[i].copy(), i)
        else:
            self.images.append(self._with_inset(image, world.x[i], rec, i))

    def _with_inset(
        self, image: Image.Image, true_state: FloatArray, rec: dict[str, FloatArray], i: int
    ) -> Image.Image:
        """A corrected observer's frame with the lane-frame inset beside it (row ``i`` of the
        records); others as they are. ``true_state (7,)``: the recorder draws the truth; the
        observer never saw it."""
        if "set_lower" not in rec:
            return image
        inset = lane_inset(
            true_state,
            rec["y_h"][i],
            rec["set_lower"][i],
            rec["set_upper"][i],
            rec["x_hat"][i],
            height=image.height,
        )
        return side_by_side(image, inset)

    def after_control(self, u: FloatArray, memory: ControllerMemory, dt: float) -> None:
        hook = getattr(self.inner, "after_control", None)
        if hook is not None:
            hook(u, memory, dt)
        if self._pending is not None:
            image, true_state, i = self._pending
            self._pending = None
            self.images.append(self._with_inset(image, true_state, self.step_record(), i))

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
    corrector: str = "paper",
    monitor: bool = False,
) -> EpisodeFiles:
    """Run the grid scenario ``track-weather-controller`` with ``observer``; write the files.

    With the ``corrected`` observer (``contract``: a file or a shipped name), every GIF frame
    also shows a lane-frame inset with the predicted set and the corrector's choice, and (with
    ``environment``, for the correctors that pick a state) the inferred environment from the
    shipped estimator. ``corrector`` and ``monitor`` choose the corrected loop
    (:func:`percorr.experiment.observers.make_loop`); the files are then named by its label,
    e.g. ``T1-W1-C1-corrected-value-monitor.gif``.
    """
    from percorr.experiment.corrected import CorrectedObserver

    scenario = grid_scenario(track, weather, controller)
    world = World([scenario])
    loop = make_loop(observer, contract, corrector, monitor)
    ctrl = loop.make_controller([scenario])
    obs = loop.observer
    if environment and isinstance(obs, CorrectedObserver):
        from percorr.contracts.environment import load_environment_estimator
        from percorr.runtime.environment import EnvironmentMonitor

        obs.environment = EnvironmentMonitor(load_environment_estimator(), world.dt)
    rec = Recorder(obs, every=every, scale=scale)
    total = int(np.ceil(scenario.timeout / world.dt))
    with Progress(total, f"episode {scenario.name}", enabled=progress) as bar:
        log: EpisodeLog = run_closed_loop(
            world, ctrl, rec, seed=seed, on_step=lambda i, n: bar.update(i)
        )
    return write_episode_files(world, log, rec, 0, loop.label, out, fps=fps)


def write_episode_files(
    world: World,
    log: EpisodeLog,
    rec: Recorder,
    index: int,
    label: str,
    out: Path,
    fps: float = 20.0,
) -> EpisodeFiles:
    """The GIF of ``rec`` and a top-down plot of scene ``index`` of a finished run."""
    scenario = world.scenarios[index]
    result = results_from_log([scenario], _scene_log(log, index), label)[0]
    out.mkdir(parents=True, exist_ok=True)
    stem = f"{scenario.name}-{label}"
    gif = save_gif(rec.images, out / f"{stem}.gif", fps=fps / rec.every)
    trk = world.tracks[index]
    s = np.linspace(-10.0, trk.length + 60.0, 600)
    centre = np.stack(trk.pose_at(s), axis=-1)
    alive = np.concatenate([[True], log.running[:, index]])
    ego_xy = log.ego_pose[alive, index, :2]
    lead_xy = log.lead_pose[alive, index, :2]
    events = []
    if result.violation in ("collision", "lane_departure"):
        events.append((float(ego_xy[-1, 0]), float(ego_xy[-1, 1]), result.violation))
    status = "finished" if result.finished else result.violation
    title = f"{scenario.name} with the {label} observer: {status}"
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


def _scene_log(log: EpisodeLog, i: int) -> EpisodeLog:
    """Scene ``i`` of a batched log as a batch of one."""
    keep = slice(i, i + 1)
    return EpisodeLog(
        dt=log.dt,
        x=log.x[:, keep],
        y=log.y[:, keep],
        u=log.u[:, keep],
        ego_pose=log.ego_pose[:, keep],
        lead_pose=log.lead_pose[:, keep],
        running=log.running[:, keep],
        outcome=log.outcome[keep],
        end_time=log.end_time[keep],
        extras={k: v[:, keep] for k, v in log.extras.items()},
    )
