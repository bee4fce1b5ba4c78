"""A Gymnasium environment around one scenario of the world.

Observation: ``{"image": (H, W, 3) uint8 camera frame, "depth": (H, W) float32 planar depth [m]
(CARLA's depth camera, decoded), "speed": (1,) float32 ego speed [m/s]}``.
Action: ``(3,) float32`` throttle [0, 1], brake [0, 1], steer [-1, 1] (CARLA ranges; negative steer
turns left). Reward: metres of progress along the lane per step, minus 100 on a safety violation.
``terminated`` on the finish line or an unsafe state, ``truncated`` on the scenario's timeout.
``info`` carries the ground truth (``x``, the perfect observation ``y_star``, ``outcome``) for
comparison and labelling; a policy that claims to use perception only must not read it.

Usage::

    import gymnasium as gym
    import percorr.envs  # registers the id
    env = gym.make("percorr/ACC-v0", track="T1", weather="W3")
    obs, info = env.reset(seed=0)
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from percorr.sim.camera import CameraConfig
from percorr.sim.scenario import Scenario
from percorr.sim.world import OUTCOMES, RUNNING, TIMEOUT, World
from percorr.types import P_E, observation_from_state

__all__ = ["ENV_ID", "AccEnv"]

ENV_ID = "percorr/ACC-v0"


class AccEnv(gym.Env[dict[str, np.ndarray], np.ndarray]):
    """Ego car behind a lead car on one track, in one weather, seen through the ego camera."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}  # noqa: RUF012

    def __init__(
        self,
        scenario: Scenario | None = None,
        track: str = "T1",
        weather: str = "W6",
        camera: CameraConfig | None = None,
        render_mode: str | None = None,
    ) -> None:
        self.scenario = (
            scenario
            if scenario is not None
            else Scenario(name=f"{track}-{weather}", track=track, weather=weather)
        )
        self.world = World([self.scenario], camera=camera)
        cfg = self.world.camera
        self.observation_space = spaces.Dict(  # type: ignore[assignment]
            {
                "image": spaces.Box(0, 255, shape=(cfg.height, cfg.width, 3), dtype=np.uint8),
                "depth": spaces.Box(
                    0.0, cfg.max_depth, shape=(cfg.height, cfg.width), dtype=np.float32
                ),
                "speed": spaces.Box(0.0, 100.0, shape=(1,), dtype=np.float32),
            }
        )
        self.action_space = spaces.Box(
            low=np.array([0.0, 0.0, -1.0], dtype=np.float32),
            high=np.array([1.0, 1.0, 1.0], dtype=np.float32),
            dtype=np.float32,
        )
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unsupported render_mode {render_mode!r}")
        self.render_mode = render_mode
        self._last_image: np.ndarray | None = None

    def _observe(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        frame = self.world.render()
        self._last_image = frame.rgb[0]
        x = self.world.x
        obs = {
            "image": frame.rgb[0].copy(),
            "depth": np.minimum(frame.depth[0], np.float32(self.world.camera.max_depth)),
            "speed": np.clip(x[0:1, 2], 0.0, 100.0).astype(np.float32),
        }
        info = {
            "x": x[0],
            "y_star": observation_from_state(x)[0],
            "outcome": OUTCOMES[int(self.world.outcome[0])],
            "time": self.world.time,
        }
        return obs, info

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        # One generator per episode: the world's is derived from the env's seeded np_random.
        episode_seed = int(self.np_random.integers(0, 2**31 - 1))
        self.world.reset(episode_seed)
        return self._observe()

    def step(
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        a = np.asarray(action, dtype=np.float64).reshape(1, 3)
        before = self.world.x[0, P_E]
        self.world.step(a)
        obs, info = self._observe()
        outcome = int(self.world.outcome[0])
        reward = float(self.world.x[0, P_E] - before)
        if outcome in (2, 3):
            reward -= 100.0
        terminated = outcome != RUNNING and outcome != TIMEOUT
        truncated = outcome == TIMEOUT
        return obs, reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:  # type: ignore[override]
        if self.render_mode == "rgb_array":
            if self._last_image is None:
                self._observe()
            assert self._last_image is not None
            return self._last_image.copy()
        return None


if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="percorr.envs.acc:AccEnv", max_episode_steps=None)
