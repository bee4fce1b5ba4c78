"""The Gymnasium wrappers: h on ACC-v0's camera, and the runtime between it and the agent."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils import seeding
from gymnasium.utils.env_checker import check_env

from percorr.contracts import load_default_contract
from percorr.control import make_controller
from percorr.envs import AccEnv
from percorr.errors import ConfigError
from percorr.experiment.corrected import CorrectedObserver
from percorr.experiment.runner import run_closed_loop
from percorr.perception import LearnedObserver, load_perception
from percorr.runtime import (
    ChassisTracker,
    ConsistencyMonitor,
    CorrectionPipeline,
    MonitorConfig,
    RuntimeCorrector,
    load_invariant_set,
)
from percorr.sim.scenario import Scenario
from percorr.sim.vehicle import Chassis
from percorr.sim.world import World
from percorr.wrappers import AccKnownState, CorrectionWrapper, PerceptionWrapper

SCENARIO = Scenario(name="T1-W4", track="T1", weather="W4", timeout=5.0)


class Agent:
    """C1 as an agent: it keeps its own memory (and so its own lead-speed estimate)."""

    def __init__(self) -> None:
        self.c = make_controller("C1")
        self.memory = self.c.init_memory(1, 20.0)

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        y = np.asarray(obs["y"], dtype=np.float64).reshape(1, 3)
        v = np.asarray(obs["speed"], dtype=np.float64).reshape(1)
        u, self.memory = self.c.act(y, v, self.memory, 0.05)
        return u[0]

    def lead_speed(self) -> np.ndarray:
        return np.asarray(self.memory.lead_speed, dtype=np.float64)


def _wrapped(agent: Agent, monitor: bool = False, contract: str = "default") -> CorrectionWrapper:
    """The shipped default reads h's confidence after y; ``bnn`` reads y alone."""
    corrector = RuntimeCorrector(load_default_contract(contract), load_invariant_set())
    mon = ConsistencyMonitor(MonitorConfig(), ChassisTracker(Chassis())) if monitor else None
    confidence = contract == "default"
    env = PerceptionWrapper(AccEnv(SCENARIO), confidence=confidence)
    return CorrectionWrapper(
        env,
        CorrectionPipeline(corrector, monitor=mon),
        AccKnownState(agent.lead_speed),
        extra_keys=("confidence",) if confidence else (),
    )


@pytest.mark.filterwarnings("ignore:.*different from the unwrapped version")
def test_the_wrapped_environment_passes_gymnasium_checker() -> None:
    check_env(_wrapped(Agent(), monitor=True), skip_render_check=True)


def test_the_agent_sees_corrected_observations_and_info_says_how() -> None:
    agent = Agent()
    env = _wrapped(agent)
    obs, info = env.reset(seed=3)
    for _ in range(10):
        rec = info["correction"]
        assert rec["set_lower"].shape == (3,) and np.all(rec["set_lower"] <= rec["set_upper"])
        # the corrected observation is h* of the chosen state, which lies in the set
        x_hat = rec["x_hat"]
        assert np.all(x_hat[[4, 5]] >= rec["set_lower"][:2] - 1e-12)
        assert np.all(x_hat[[4, 5]] <= rec["set_upper"][:2] + 1e-12)
        np.testing.assert_allclose(obs["y"][:2], x_hat[[4, 5]])
        obs, _, terminated, truncated, info = env.step(agent.act(obs))
        if terminated or truncated:
            break


@pytest.mark.parametrize("contract", ["default", "bnn"])
def test_the_wrapper_corrects_as_percorrs_own_loop_does(contract: str) -> None:
    """The same scene through the Gymnasium interface (float32 speeds, one scene) and through
    the batched closed loop: the same corrected observations, to float32 rounding, over 1 s
    (with the default, h's confidence columns reach the contract the same way in both)."""
    agent = Agent()
    env = _wrapped(agent, contract=contract)
    obs, _ = env.reset(seed=3)
    seen = []
    for _ in range(20):
        seen.append(obs["y"].copy())
        obs, *_ = env.step(agent.act(obs))
    episode_seed = int(seeding.np_random(3)[0].integers(0, 2**31 - 1))
    corrector = RuntimeCorrector(load_default_contract(contract), load_invariant_set())
    observer = CorrectedObserver(LearnedObserver(load_perception()), corrector)
    world = World([SCENARIO])
    log = run_closed_loop(world, make_controller("C1"), observer, seed=episode_seed, max_steps=20)
    np.testing.assert_allclose(np.stack(seen), log.y[:, 0], atol=2e-3)


def test_the_wrapper_needs_a_dictionary_with_the_perception_output() -> None:
    corrector = RuntimeCorrector(load_default_contract("default"), load_invariant_set())
    with pytest.raises(ConfigError, match="'y'"):
        CorrectionWrapper(AccEnv(SCENARIO), CorrectionPipeline(corrector))
    # the default reads h's confidence after y: without it the wrapper says how to pass it
    with pytest.raises(ConfigError, match=r"reads 13 columns.*confidence=True"):
        CorrectionWrapper(PerceptionWrapper(AccEnv(SCENARIO)), CorrectionPipeline(corrector))
    with pytest.raises(ConfigError, match="observes no"):
        CorrectionWrapper(
            PerceptionWrapper(AccEnv(SCENARIO)),
            CorrectionPipeline(corrector),
            extra_keys=("confidence",),
        )
