"""Another seed, another output: the counterpart of each "same seed, same output" test.

A run that repeats bit for bit under the same seed proves little if it ignores the seed; each
test here takes the subject of one determinism test (named in its docstring), changes only the
seed, and asserts that the output changes while a repeat with the first seed does not.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

import percorr.envs.acc  # noqa: F401  (registers the id)
from percorr.contracts import BoundedErrorContract
from percorr.control import make_batch_controller
from percorr.envs.acc import ENV_ID
from percorr.experiment.corrected import CorrectedObserver
from percorr.experiment.grid import select_scenarios
from percorr.experiment.invariant_set import check_one_step
from percorr.experiment.runner import run_closed_loop
from percorr.perception import LearnedObserver, load_perception
from percorr.perception.data import DataConfig, generate_dataset
from percorr.perception.networks import PerceptionNet, init_weights
from percorr.perception.perfect import perfect_observer
from percorr.perception.train import TrainConfig, train_on_dataset
from percorr.rng import make_rng
from percorr.runtime.corrector import RuntimeCorrector
from percorr.runtime.invariant import load_invariant_set
from percorr.runtime.lane_filter import LaneFilter
from percorr.runtime.risk import RiskFunction
from percorr.search.falsify import UniformSampler, VerifaiSampler
from percorr.sim.scenario import Scenario
from percorr.sim.vehicle import Chassis
from percorr.sim.world import World
from percorr.studies.synthetic import make_synthetic_dataset
from percorr.types import Y_D_L, Y_THETA


def test_env_reset_other_seed_other_frames() -> None:
    """Counterpart of tests/envs/test_acc.py::test_registered_and_deterministic."""
    env = gym.make(ENV_ID, track="T2", weather="W1")
    a = np.array([0.4, 0.0, 0.02], dtype=np.float32)

    def frames(seed: int) -> tuple[np.ndarray, np.ndarray]:
        obs, _ = env.reset(seed=seed)
        nxt, *_ = env.step(a)
        return obs["image"], nxt["image"]

    first, again, other = frames(5), frames(5), frames(6)
    np.testing.assert_array_equal(first[0], again[0])
    np.testing.assert_array_equal(first[1], again[1])
    assert not np.array_equal(first[0], other[0])  # the render noise follows the seed
    assert not np.array_equal(first[1], other[1])


def test_corrected_run_other_seed_other_run() -> None:
    """Counterpart of tests/experiment/test_corrected.py::
    test_the_same_seed_gives_the_same_corrected_run_bit_for_bit (the render noise follows the
    seed, so h's readings, the sets and the corrections do)."""
    scenarios = select_scenarios(["T2-W3-C1", "T1-W6-C3"])
    ppc = BoundedErrorContract(
        ("theta", "d_L", "d_F"), (0, 1, 2), (-0.03, -0.3, -1.5), (0.03, 0.3, 1.5), 20, make_rng(0)
    )

    def run(seed: int) -> dict[str, np.ndarray]:
        corrector = RuntimeCorrector(ppc, load_invariant_set(), RiskFunction.paper())
        observer = CorrectedObserver(LearnedObserver(load_perception()), corrector)
        log = run_closed_loop(
            World(scenarios), make_batch_controller(["C1", "C3"]), observer, seed=seed, max_steps=8
        )
        return {"y": log.y, **log.extras}

    a, b, c = run(3), run(3), run(4)
    np.testing.assert_array_equal(a["y"], b["y"])
    assert not np.array_equal(a["y"], c["y"])
    assert not np.array_equal(a["y_hat"], c["y_hat"])


def _filtered(seed: int, steps: int = 40) -> np.ndarray:
    """The lane filter on noisy copies of h* while C1 drives T1 (as in test_lane_filter)."""
    world = World([Scenario(name="a", track="T1", weather="W6", controller="C1", ego_offset=0.4)])
    world.reset(seed)
    ctrl = make_batch_controller(["C1"])
    memory = ctrl.init_memory(1, world.set_speed)
    rng = make_rng(seed)
    filt = LaneFilter(Chassis())
    filt.reset(1)
    out = []
    for _ in range(steps):
        x = world.x
        y = perfect_observer(x)
        y[:, Y_D_L] += 0.5 * rng.standard_normal(1)
        y[:, Y_THETA] += 0.05 * rng.standard_normal(1)
        out.append(filt.update(y, world.ego_speed))
        u, memory = ctrl.act(perfect_observer(x), world.ego_speed, memory, world.dt)
        filt.control(u)
        world.step(u)
    return np.stack(out)


def test_lane_filter_other_seed_other_estimates() -> None:
    """Counterpart of tests/runtime/test_lane_filter.py::
    test_exact_measurements_are_followed_closely_and_runs_repeat_bit_for_bit."""
    a, b, c = _filtered(0), _filtered(0), _filtered(1)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_uniform_sampler_other_seed_other_points() -> None:
    """Counterpart of tests/search/test_falsify.py::test_uniform_sampler_is_seeded."""
    a = UniformSampler(3, make_rng(4)).ask(5)
    np.testing.assert_array_equal(a, UniformSampler(3, make_rng(4)).ask(5))
    assert not np.array_equal(a, UniformSampler(3, make_rng(5)).ask(5))


@pytest.mark.parametrize("kind", ["ce", "sa", "mab"])
def test_verifai_samplers_other_seed_other_points(kind: str) -> None:
    """Counterpart of tests/search/test_falsify.py::
    test_verifai_samplers_are_seeded_and_keep_to_their_own_generators."""
    pytest.importorskip("verifai")
    params = {
        "ce": {"alpha": 0.9, "thres": 0.3, "buckets": 5},
        "mab": {"alpha": 0.9, "thres": 0.3, "buckets": 5},
        "sa": {"T": 0.5, "decay_rate": 0.9, "iterations": 20},
    }[kind]

    def points(seed: int) -> np.ndarray:
        s = VerifaiSampler(kind, 4, seed=seed, params=params)
        u = s.ask(6)
        s.tell(np.sqrt(np.mean((u - 0.9) ** 2, axis=1)) - 0.15)
        return np.concatenate([u, s.ask(6)])

    a = points(11)
    np.testing.assert_array_equal(a, points(11))
    assert not np.array_equal(a, points(12))


def test_one_step_check_other_seed_other_samples() -> None:
    """Counterpart of tests/experiment/test_invariant_set.py::
    test_quick_computation_is_invariant_and_deterministic (its check of R is seeded)."""
    r = load_invariant_set()
    _, a = check_one_step(r, n=64, seed=7, controllers=("C1",))
    _, b = check_one_step(r, n=64, seed=7, controllers=("C1",))
    _, c = check_one_step(r, n=64, seed=8, controllers=("C1",))
    np.testing.assert_array_equal(a["next_C1"], b["next_C1"])
    assert not np.array_equal(a["x"], c["x"])
    assert not np.array_equal(a["next_C1"], c["next_C1"])


def test_split_other_seed_other_partition() -> None:
    """Counterpart of tests/contracts/test_dataset.py::test_split_is_a_seeded_partition."""
    ds = make_synthetic_dataset(101, make_rng(0))
    a = ds.split((0.6, 0.2, 0.2), make_rng(3))[0]
    np.testing.assert_array_equal(a.X, ds.split((0.6, 0.2, 0.2), make_rng(3))[0].X)
    b = ds.split((0.6, 0.2, 0.2), make_rng(4))[0]
    assert len(b) == len(a) and not np.array_equal(a.X, b.X)


def test_init_other_seed_other_weights() -> None:
    """Counterpart of tests/perception/test_networks.py::
    test_init_is_seeded_and_leaves_global_rng."""
    a, b, c = PerceptionNet(), PerceptionNet(), PerceptionNet()
    init_weights(a, torch.Generator().manual_seed(5))
    init_weights(b, torch.Generator().manual_seed(5))
    init_weights(c, torch.Generator().manual_seed(6))
    assert all(torch.equal(p, q) for p, q in zip(a.parameters(), b.parameters(), strict=True))
    convs = [
        (m.weight, n.weight)
        for m, n in zip(a.modules(), c.modules(), strict=True)
        if isinstance(m, torch.nn.Conv2d)
    ]
    assert len(convs) > 10  # every convolution's weights follow the seed (biases are zero)
    assert not any(torch.equal(p, q) for p, q in convs)


def test_training_other_seed_other_weights() -> None:
    """Counterpart of tests/perception/test_train_weights.py::test_training_is_seeded (the
    initialisation and the batch order follow ``TrainConfig.seed``)."""
    cfg_data = DataConfig(weathers=("TR01", "TR05"), chunk=32)
    ds = generate_dataset(cfg_data, 16, seed=9)

    def weights(seed: int) -> list[torch.Tensor]:
        cfg = TrainConfig(n_train=16, n_val=16, epochs=1, batch_size=8, warmup_steps=1, seed=seed)
        return list(train_on_dataset(ds, None, cfg)[0].state_dict().values())

    a, b, c = weights(4), weights(4), weights(5)
    assert all(torch.equal(p, q) for p, q in zip(a, b, strict=True))
    assert not all(torch.equal(p, q) for p, q in zip(a, c, strict=True))
