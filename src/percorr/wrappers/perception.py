"""``PerceptionWrapper``: the ACC environment's camera images turned into h's observation.

``percorr/ACC-v0`` observes ``{"image", "depth", "speed"}``; wrapped, it observes
``{"y": (3,) float64 (theta [rad], d_L [m], d_F [m]), "speed": (1,) float32 [m/s]}``, with ``y``
computed by the learned perception h from the image and depth alone (lost lane boundaries held
as in the closed loop). ``confidence=True`` adds ``"confidence": (10,) float64``, what h computed
about the frame (:data:`~percorr.perception.learned.CONFIDENCE_COLUMNS`, in that order), which
the shipped default contract reads after ``y``; ``keep_images=True`` keeps the two images beside
it.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from percorr.perception import LearnedObserver, LearnedPerception, load_perception
from percorr.perception.learned import CONFIDENCE_COLUMNS
from percorr.types import NO_LEAD_DISTANCE

__all__ = ["PerceptionWrapper", "observation_space_y"]


def observation_space_y() -> spaces.Box:
    """The space of ``y = (theta, d_L, d_F)`` [rad, m, m]: a heading, an offset that h may read
    far off (up to 100 m), and a gap up to the "no lead" value (a corrected gap may lie below
    zero, a set's lower end in fog)."""
    return spaces.Box(
        low=np.array([-np.pi, -100.0, -NO_LEAD_DISTANCE]),
        high=np.array([np.pi, 100.0, NO_LEAD_DISTANCE]),
        dtype=np.float64,
    )


class PerceptionWrapper(gym.ObservationWrapper[dict[str, np.ndarray], np.ndarray, Any]):
    """Learned perception h between the ACC environment's camera and the agent.

    Args:
        env: ``percorr/ACC-v0`` (or any environment observing ``image``, ``depth``, ``speed``
            from percorr's camera).
        perception: h (default: the shipped weights).
        keep_images: also pass ``image`` and ``depth`` on.
        confidence: also pass h's confidence about the frame on, as ``confidence``.
    """

    def __init__(
        self,
        env: gym.Env[dict[str, np.ndarray], np.ndarray],
        perception: LearnedPerception | None = None,
        keep_images: bool = False,
        confidence: bool = False,
    ) -> None:
        super().__init__(env)
        self.h = LearnedObserver(perception if perception is not None else load_perception())
        self.keep_images = keep_images
        self.confidence = confidence
        inner = env.observation_space
        assert isinstance(inner, spaces.Dict)
        parts: dict[str, spaces.Space[Any]] = {"y": observation_space_y(), "speed": inner["speed"]}
        if confidence:
            n = len(CONFIDENCE_COLUMNS)
            parts["confidence"] = spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float64)
        if keep_images:
            parts["image"], parts["depth"] = inner["image"], inner["depth"]
        self.observation_space = spaces.Dict(parts)  # type: ignore[assignment]

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        self.h.reset(1)
        return super().reset(seed=seed, options=options)

    def observation(self, observation: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        rgb, depth = observation["image"], observation["depth"]
        y = self.h.observe_images(rgb[None], depth[None])[0]
        out = {"y": np.asarray(y, dtype=np.float64), "speed": observation["speed"]}
        if self.confidence:
            out["confidence"] = np.asarray(self.h.confidence[0], dtype=np.float64)
        if self.keep_images:
            out["image"], out["depth"] = rgb, depth
        return out
