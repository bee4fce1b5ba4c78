"""The batched closed loop: world -> observer -> controller -> world, for B scenes at once."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from percorr.control import BatchController, ControllerMemory
from percorr.perception.perfect import perfect_observer
from percorr.sim.camera import Frame
from percorr.sim.world import World
from percorr.types import FloatArray, IntArray

__all__ = ["EpisodeLog", "Observer", "ObserverHooks", "PerfectObs", "run_closed_loop"]


class Observer(Protocol):
    """Turns the world's sensors into observations ``y (B, 3)``.

    ``observe`` returns ``(y, frame)``; ``frame`` is the camera frame when one was rendered (for
    recording), else ``None``. Image-based observers must use only ``frame.rgb`` and
    ``frame.depth`` — never the labels and never the world's true state.
    """

    name: str

    def reset(self, batch: int) -> None: ...

    def observe(self, world: World, need_frame: bool) -> tuple[FloatArray, Frame | None]: ...


class ObserverHooks(Protocol):
    """Optional extras an observer may have; the runner uses each one it finds.

    * ``after_control(u, memory, dt)``: called after the controller acted on this step's
      observation, with the controls ``(B, 3)`` and the controller's new memory (what the car
      knows: applied commands, the controller's lead-speed estimate).
    * ``step_record()``: arrays of this step to keep in :attr:`EpisodeLog.extras`, each
      ``(B, ...)``; the log stacks them over steps to ``(T, B, ...)``.
    """

    def after_control(self, u: FloatArray, memory: ControllerMemory, dt: float) -> None: ...

    def step_record(self) -> dict[str, FloatArray]: ...


@dataclass
class PerfectObs:
    """h* in the loop: reads the true state (renders only when a frame is wanted)."""

    name: str = "perfect"

    def reset(self, batch: int) -> None:
        del batch

    def observe(self, world: World, need_frame: bool) -> tuple[FloatArray, Frame | None]:
        frame = world.render() if need_frame else None
        return perfect_observer(world.x), frame


@dataclass
class EpisodeLog:
    """Everything recorded from one batched run. ``T`` steps, ``B`` scenes."""

    dt: float
    x: FloatArray  # (T + 1, B, 7) ground truth, including the initial state
    y: FloatArray  # (T, B, 3) observations fed to the controller
    u: FloatArray  # (T, B, 3) controls
    ego_pose: FloatArray  # (T + 1, B, 3) world x, y, yaw of the ego
    lead_pose: FloatArray  # (T + 1, B, 3) world x, y, yaw of the lead
    running: np.ndarray  # (T, B) bool: scene was still running at step t
    outcome: IntArray  # (B,) final outcome codes (see percorr.sim.world.OUTCOMES)
    end_time: FloatArray  # (B,) [s] when each episode ended
    frames: list[Frame] = field(default_factory=list)
    extras: dict[str, FloatArray] = field(default_factory=dict)  # (T, B, ...) observer records


def run_closed_loop(
    world: World,
    controller: BatchController,
    observer: Observer,
    seed: int = 0,
    record_frames: bool = False,
    max_steps: int | None = None,
    on_step: Callable[[int, int], None] | None = None,
) -> EpisodeLog:
    """Run every scene of ``world`` to its end (finish, violation or timeout).

    ``on_step(step, n_running)`` is called after each step (progress display).
    """
    world.reset(seed)
    observer.reset(world.batch)
    memory: ControllerMemory = controller.init_memory(world.batch, world.set_speed)
    xs = [world.x]
    poses = [world.ego[:, :3].copy()]
    leads = [world.lead_pose_world()]
    ys: list[FloatArray] = []
    us: list[FloatArray] = []
    running: list[np.ndarray] = []
    frames: list[Frame] = []
    records: dict[str, list[FloatArray]] = {}
    after_control = getattr(observer, "after_control", None)
    step_record = getattr(observer, "step_record", None)
    limit = max_steps if max_steps is not None else int(np.ceil(world.timeout.max() / world.dt)) + 1
    step = 0
    while not world.all_done and step < limit:
        y, frame = observer.observe(world, record_frames)
        if record_frames and frame is not None:
            frames.append(frame)
        u, memory = controller.act(y, world.ego_speed, memory, world.dt)
        if after_control is not None:
            after_control(u, memory, world.dt)
        if step_record is not None:
            for key, value in step_record().items():
                records.setdefault(key, []).append(np.asarray(value))
        running.append(~world.done)
        world.step(u)
        ys.append(y)
        us.append(u)
        xs.append(world.x)
        poses.append(world.ego[:, :3].copy())
        leads.append(world.lead_pose_world())
        step += 1
        if on_step is not None:
            on_step(step, int((~world.done).sum()))
    return EpisodeLog(
        dt=world.dt,
        x=np.stack(xs),
        y=np.stack(ys) if ys else np.zeros((0, world.batch, 3)),
        u=np.stack(us) if us else np.zeros((0, world.batch, 3)),
        ego_pose=np.stack(poses),
        lead_pose=np.stack(leads),
        running=np.stack(running) if running else np.zeros((0, world.batch), dtype=bool),
        outcome=world.outcome.copy(),
        end_time=world.end_time.copy(),
        frames=frames,
        extras={k: np.stack(v) for k, v in records.items()},
    )
