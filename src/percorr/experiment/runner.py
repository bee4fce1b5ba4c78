"""The batched closed loop: world -> observer -> controller -> world, for B scenes at once."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from percorr.control import BatchController, ControllerMemory, select_memory
from percorr.perception.perfect import perfect_observer
from percorr.sim.camera import Frame
from percorr.sim.world import World, WorldView
from percorr.types import FloatArray, IntArray

__all__ = [
    "EpisodeLog",
    "Observer",
    "ObserverHooks",
    "PerfectObs",
    "log_scenes",
    "run_closed_loop",
]


class Observer(Protocol):
    """Turns the world's sensors into observations ``y (A, 3)``.

    ``observe`` returns ``(y, frame)``; ``frame`` is the camera frame when one was rendered (for
    recording), else ``None``. Image-based observers must use only ``frame.rgb`` and
    ``frame.depth`` — never the labels and never the world's true state. The runner hands
    ``observe`` a :class:`~percorr.sim.world.WorldView` of the ``A`` scenes still running.
    """

    name: str

    def reset(self, batch: int) -> None: ...

    def observe(
        self, world: World | WorldView, need_frame: bool
    ) -> tuple[FloatArray, Frame | None]: ...


class ObserverHooks(Protocol):
    """Optional extras an observer may have; the runner uses each one it finds.

    * ``after_control(u, memory, dt)``: called after the controller acted on this step's
      observation, with the controls ``(A, 3)`` and the controller's new memory (what the car
      knows: applied commands, the controller's lead-speed estimate).
    * ``step_record()``: arrays of this step to keep in :attr:`EpisodeLog.extras`, each
      ``(A, ...)``; the log stacks them over steps to ``(T, B, ...)`` (NaN where a scene had
      ended).
    * ``select(rows)``: keep only the scenes ``rows`` of the current ones (in that order), the
      others having ended. An observer without it keeps every scene in the batch to the end:
      the ended ones are still rendered and observed, as a batch of fixed size.
    """

    def after_control(self, u: FloatArray, memory: ControllerMemory, dt: float) -> None: ...

    def step_record(self) -> dict[str, FloatArray]: ...

    def select(self, rows: IntArray) -> None: ...


@dataclass
class PerfectObs:
    """h* in the loop: reads the true state (renders only when a frame is wanted)."""

    name: str = "perfect"

    def reset(self, batch: int) -> None:
        del batch

    def select(self, rows: IntArray) -> None:
        del rows

    def observe(
        self, world: World | WorldView, need_frame: bool
    ) -> tuple[FloatArray, Frame | None]:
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
    seed: int | Sequence[int] = 0,
    record_frames: bool = False,
    max_steps: int | None = None,
    on_step: Callable[[int, int], None] | None = None,
) -> EpisodeLog:
    """Run every scene of ``world`` to its end (finish, violation or timeout).

    ``seed``: the run's seed, or one per scene (several seeds of a scenario in one batch; see
    :meth:`~percorr.sim.world.World.reset`). A scene that has ended leaves the batch: it is no
    longer rendered, observed or controlled, and its rows of the log hold NaN (``y``, records)
    and zeros (``u``) from then on. Since the world's streams are per scene and the observers'
    numerics per row, a scene's run is the same alone or in any batch. (An observer or
    controller without ``select`` keeps the batch at full size; see :class:`ObserverHooks`.)
    ``on_step(step, n_running)`` is called after each step (progress display).
    """
    world.reset(seed)
    observer.reset(world.batch)
    memory: ControllerMemory = controller.init_memory(world.batch, world.set_speed)
    b = world.batch
    shrink = hasattr(observer, "select")
    active = np.flatnonzero(~world.done) if shrink else np.arange(b)
    if active.size < b:
        observer.select(active)  # type: ignore[attr-defined]
        controller = _select_controller(controller, active)
        memory = select_memory(memory, active)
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
        view = world.view(active)
        y_a, frame = observer.observe(view, record_frames)  # type: ignore[arg-type]
        if record_frames and frame is not None:
            frames.append(frame)
        u_a, memory = controller.act(y_a, view.ego_speed, memory, world.dt)
        if after_control is not None:
            after_control(u_a, memory, world.dt)
        if step_record is not None:
            for key, value in step_record().items():
                records.setdefault(key, []).append(_scatter(np.asarray(value), active, b))
        running.append(~world.done)
        u = np.zeros((b, 3))
        u[active] = u_a
        world.step(u)
        ys.append(_scatter(np.asarray(y_a, dtype=np.float64), active, b))
        us.append(u)
        xs.append(world.x)
        poses.append(world.ego[:, :3].copy())
        leads.append(world.lead_pose_world())
        step += 1
        if shrink:
            still = np.flatnonzero(~world.done[active])
            if still.size < active.size:
                observer.select(still)  # type: ignore[attr-defined]
                controller = _select_controller(controller, still)
                memory = select_memory(memory, still)
                active = active[still]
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


def log_scenes(log: EpisodeLog, scenes: IntArray | slice) -> EpisodeLog:
    """The part of ``log`` that belongs to the scenes ``scenes`` (their columns)."""
    return EpisodeLog(
        dt=log.dt,
        x=log.x[:, scenes],
        y=log.y[:, scenes],
        u=log.u[:, scenes],
        ego_pose=log.ego_pose[:, scenes],
        lead_pose=log.lead_pose[:, scenes],
        running=log.running[:, scenes],
        outcome=log.outcome[scenes],
        end_time=log.end_time[scenes],
        frames=[],
        extras={k: v[:, scenes] for k, v in log.extras.items()},
    )


def _select_controller(controller: BatchController, rows: IntArray) -> BatchController:
    """The controller of the rows ``rows`` (a controller without ``select`` acts per row and
    serves any batch)."""
    select = getattr(controller, "select", None)
    return select(rows) if select is not None else controller


def _scatter(value: np.ndarray, rows: IntArray, batch: int) -> np.ndarray:
    """``(A, ...)`` values of the running rows as ``(B, ...)`` (NaN elsewhere)."""
    if value.shape[:1] == (batch,) and rows.size == batch:
        return value
    out = np.full((batch, *value.shape[1:]), np.nan)
    out[rows] = value
    return out
