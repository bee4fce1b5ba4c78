"""The Gymnasium environment."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium.utils.env_checker import check_env

import percorr.envs.acc  # noqa: F401  (registers the id)
from percorr.envs.acc import ENV_ID, AccEnv


def test_env_passes_gymnasium_checker() -> None:
    env = gym.make(ENV_ID, track="T1", weather="W3", render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)
    assert isinstance(env.unwrapped, AccEnv)


def test_registered_and_deterministic() -> None:
    env = gym.make(ENV_ID, track="T2", weather="W1")
    obs1, info1 = env.reset(seed=5)
    a = np.array([0.4, 0.0, 0.02], dtype=np.float32)
    o1, r1, term1, trunc1, _ = env.step(a)
    obs2, _ = env.reset(seed=5)
    o2, r2, _, _, _ = env.step(a)
    np.testing.assert_array_equal(obs1["image"], obs2["image"])
    np.testing.assert_array_equal(o1["image"], o2["image"])
    assert r1 == r2 and not term1 and not trunc1
    assert info1["x"].shape == (7,)
    # Progress reward: about speed * dt metres.
    assert 0.5 < r1 < 1.2
