"""Seeded image + label sets for training and evaluating the perception networks.

Each sample is one rendered camera frame of a random, static situation of the driving world:

* track: uniformly one of ``tracks`` (default T1, T2, T3), ego station uniform on the track;
* ego pose: lateral offset ``d_L ~ U(-offset_max, offset_max)``, heading
  ``theta ~ N(0, heading_std)`` clipped to ``+-heading_max``;
* lead: with probability ``no_lead_share`` none in view (placed ``no_lead_gap`` ahead), else a
  centre-to-centre gap ``d_F ~ U(gap_min, gap_max)`` on the lane centre, brake lights on with
  probability ``braking_share``;
* weather: uniformly one of ``weathers``, by default the twenty training presets TR01-TR20
  (benign to moderate: day, dusk and night, dry and wet, fog and rain from none to heavy). The
  six test presets W1-W6 are refused for training.

Labels are the renderer's: the lead box and visibility, the ego-lane boundary mask; the true
``y* = (theta, d_L, d_F)`` comes from the world state. The same config and seed give the same
arrays bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from percorr.errors import ConfigError
from percorr.rng import make_rng
from percorr.sim.camera import CameraConfig, Frame, Renderer
from percorr.sim.scenario import Scenario
from percorr.sim.track import resolve_track
from percorr.sim.weather import TEST_WEATHERS, TRAIN_WEATHERS, resolve_weather
from percorr.sim.world import World
from percorr.types import (
    D_F,
    D_L,
    LANE_WIDTH,
    THETA,
    BoolArray,
    Float32Array,
    FloatArray,
    IntArray,
    UInt8Array,
)

__all__ = ["DataConfig", "PerceptionDataset", "generate_dataset", "iter_frames", "load_dataset"]


@dataclass(frozen=True)
class DataConfig:
    """The distribution of situations a data set is drawn from (see the module docstring)."""

    weathers: tuple[str, ...] = TRAIN_WEATHERS
    tracks: tuple[str, ...] = ("T1", "T2", "T3")
    offset_max: float = 1.4  # [m] largest |d_L|
    heading_std: float = 0.06  # [rad]
    heading_max: float = 0.25  # [rad] largest |theta|
    gap_min: float = 6.0  # [m] smallest centre-to-centre gap
    gap_max: float = 110.0  # [m] largest centre-to-centre gap
    no_lead_share: float = 0.15  # [-] share of frames without a lead in view
    no_lead_gap: float = 250.0  # [m] where the lead is put when "not in view"
    braking_share: float = 0.3  # [-] share of leads with brake lights on
    chunk: int = 64  # [-] frames rendered per batch
    allow_test_weathers: bool = False  # evaluation sets may use W1-W6; training sets may not

    def __post_init__(self) -> None:
        if not self.weathers or not self.tracks:
            raise ConfigError("DataConfig needs at least one weather and one track")
        object.__setattr__(self, "weathers", tuple(self.weathers))
        object.__setattr__(self, "tracks", tuple(self.tracks))
        test = {w.upper() for w in TEST_WEATHERS}
        bad = [w for w in self.weathers if w.upper() in test]
        if bad and not self.allow_test_weathers:
            raise ConfigError(
                f"test weather(s) {bad} must not be used for perception training "
                f"(use the training presets {TRAIN_WEATHERS[0]}..{TRAIN_WEATHERS[-1]})"
            )
        for w in self.weathers:
            resolve_weather(w)
        if not 0.0 <= self.offset_max <= 0.5 * LANE_WIDTH - 0.2:
            raise ConfigError(f"offset_max must be in [0, {0.5 * LANE_WIDTH - 0.2}] m")
        if not (0.0 <= self.heading_std and 0.0 <= self.heading_max <= 0.5):
            raise ConfigError("heading_std must be >= 0 and heading_max in [0, 0.5] rad")
        if not 5.0 <= self.gap_min < self.gap_max <= 300.0:
            raise ConfigError(
                f"need 5 <= gap_min < gap_max <= 300 m, got {self.gap_min}, {self.gap_max}"
            )
        if not 100.0 < self.no_lead_gap <= 300.0:
            raise ConfigError(f"no_lead_gap must be in (100, 300] m, got {self.no_lead_gap}")
        for key in ("no_lead_share", "braking_share"):
            if not 0.0 <= getattr(self, key) <= 1.0:
                raise ConfigError(f"{key} must be in [0, 1]")
        if self.chunk < 1:
            raise ConfigError("chunk must be >= 1")


@dataclass(frozen=True)
class PerceptionDataset:
    """``N`` rendered frames with labels (all arrays batch first).

    Attributes:
        rgb: ``(N, H, W, 3) uint8`` camera images.
        lane_mask: ``(N, H, W) uint8`` 0 none, 1 left, 2 right ego-lane boundary.
        box: ``(N, 4) float32`` [px] lead box (NaN where not visible).
        visible: ``(N,) bool`` lead geometrically visible.
        y_true: ``(N, 3) float64`` true ``(theta [rad], d_L [m], d_F [m])``.
        weather: ``(N,) int64`` index into ``weather_names``.
        depth: ``(N, H, W) float32`` [m] planar depth, or ``None`` when not kept.
    """

    rgb: UInt8Array
    lane_mask: UInt8Array
    box: Float32Array
    visible: BoolArray
    y_true: FloatArray
    weather: IntArray
    weather_names: tuple[str, ...]
    depth: Float32Array | None = field(default=None)

    def __len__(self) -> int:
        return int(self.rgb.shape[0])

    def save(self, path: str | Path) -> Path:
        """Write a compressed ``.npz`` (keep data sets out of the source tree)."""
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        arrays: dict[str, np.ndarray] = {
            "rgb": self.rgb,
            "lane_mask": self.lane_mask,
            "box": self.box,
            "visible": self.visible,
            "y_true": self.y_true,
            "weather": self.weather,
            "weather_names": np.array(self.weather_names),
        }
        if self.depth is not None:
            arrays["depth"] = self.depth
        np.savez_compressed(p, **arrays)  # type: ignore[arg-type]
        return p


def load_dataset(path: str | Path) -> PerceptionDataset:
    """Read a data set written by :meth:`PerceptionDataset.save`."""
    try:
        with np.load(Path(path), allow_pickle=False) as z:
            return PerceptionDataset(
                rgb=z["rgb"],
                lane_mask=z["lane_mask"],
                box=z["box"],
                visible=z["visible"],
                y_true=z["y_true"],
                weather=z["weather"],
                weather_names=tuple(str(s) for s in z["weather_names"]),
                depth=z["depth"] if "depth" in z.files else None,
            )
    except FileNotFoundError:
        raise ConfigError(f"data set not found: {path}") from None
    except (KeyError, ValueError, OSError) as exc:
        raise ConfigError(f"{path}: not a perception data set ({exc})") from None


def _track_lengths(tracks: tuple[str, ...]) -> dict[str, float]:
    return {t: float(resolve_track(t).length) for t in tracks}


def _draw_scenarios(
    config: DataConfig, rng: np.random.Generator, n: int, lengths: dict[str, float], tag: int
) -> tuple[list[Scenario], IntArray, BoolArray]:
    w_idx = rng.integers(0, len(config.weathers), size=n)
    t_idx = rng.integers(0, len(config.tracks), size=n)
    u = rng.random((n, 5))
    heading = np.clip(
        rng.normal(0.0, config.heading_std, size=n), -config.heading_max, config.heading_max
    )
    scenarios = []
    for i in range(n):
        track = config.tracks[int(t_idx[i])]
        lead = u[i, 0] >= config.no_lead_share
        gap = (
            config.gap_min + u[i, 1] * (config.gap_max - config.gap_min)
            if lead
            else config.no_lead_gap
        )
        scenarios.append(
            Scenario(
                name=f"data-{tag}-{i}",
                track=track,
                weather=config.weathers[int(w_idx[i])],
                gap=float(gap),
                ego_start=float(u[i, 2] * lengths[track]),
                ego_offset=float((2.0 * u[i, 3] - 1.0) * config.offset_max),
                ego_heading=float(heading[i]),
                seed=i,
            )
        )
    braking = u[:, 4] < config.braking_share
    return scenarios, w_idx.astype(np.int64), braking


def iter_frames(
    config: DataConfig,
    n: int,
    seed: int,
    camera: CameraConfig | None = None,
) -> Iterator[tuple[Frame, FloatArray, IntArray]]:
    """Yield ``(frame, y_true (b, 3), weather_index (b,))`` chunks of at most ``config.chunk``
    frames, ``n`` frames in all, reproducibly from ``seed``."""
    cam = camera if camera is not None else CameraConfig()
    lengths = _track_lengths(config.tracks)
    renderer: Renderer | None = None
    done = 0
    k = 0
    while done < n:
        m = min(config.chunk, n - done)
        rng = make_rng(np.random.SeedSequence([seed, k]))
        scenarios, w_idx, braking = _draw_scenarios(config, rng, m, lengths, k)
        world = World(scenarios, camera=cam)
        world.reset(int(rng.integers(0, 2**31 - 1)))
        world.lead_braking = braking
        if renderer is None:
            renderer = world.renderer
        frame = renderer.render(world.scene(), world.rngs)
        x = world.x
        y = np.stack([x[:, THETA], x[:, D_L], x[:, D_F]], axis=1)
        yield frame, y, w_idx
        done += m
        k += 1


def generate_dataset(
    config: DataConfig,
    n: int,
    seed: int,
    camera: CameraConfig | None = None,
    keep_depth: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> PerceptionDataset:
    """Render ``n`` labelled frames (see the module docstring); ``progress(done, n)`` per chunk."""
    if n < 1:
        raise ConfigError(f"a data set needs at least one frame, got n={n}")
    parts: list[tuple[Frame, FloatArray, IntArray]] = []
    done = 0
    for frame, y, w in iter_frames(config, n, seed, camera):
        if not keep_depth:
            frame = Frame(
                frame.rgb, frame.depth[:0], frame.lead_box, frame.lead_visible, frame.lane_mask
            )
        parts.append((frame, y, w))
        done += len(y)
        if progress is not None:
            progress(done, n)
    return PerceptionDataset(
        rgb=np.concatenate([p[0].rgb for p in parts]),
        lane_mask=np.concatenate([p[0].lane_mask for p in parts]),
        box=np.concatenate([p[0].lead_box for p in parts]),
        visible=np.concatenate([p[0].lead_visible for p in parts]),
        y_true=np.concatenate([p[1] for p in parts]),
        weather=np.concatenate([p[2] for p in parts]),
        weather_names=tuple(config.weathers),
        depth=np.concatenate([p[0].depth for p in parts]) if keep_depth else None,
    )
