"""The corrected observer in the loop: no true state reaches it, and what the evaluation records."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from percorr.contracts import BoundedErrorContract
from percorr.control import make_batch_controller
from percorr.experiment.corrected import CorrectedObserver
from percorr.experiment.evaluate import SET_COLUMNS, results_from_log
from percorr.experiment.grid import select_scenarios
from percorr.experiment.perceived import FilteredObserver, perception_for
from percorr.experiment.runner import run_closed_loop
from percorr.perception import LearnedObserver, load_perception
from percorr.rng import make_rng
from percorr.runtime.corrector import RuntimeCorrector
from percorr.runtime.invariant import load_invariant_set
from percorr.runtime.lane_filter import FILTERED_Y_COLUMNS
from percorr.runtime.risk import RiskFunction
from percorr.sim.world import World
from percorr.types import D_F, D_L, THETA, V_E, V_F


class BlindWorld:
    """A world seen through a keyhole: only what a car's own sensors could report.

    ``render()`` (the camera), ``ego_speed`` (odometry), ``camera`` and ``batch`` pass through;
    every other attribute, the true state ``x`` first of all, raises.
    """

    _allowed = frozenset({"render", "ego_speed", "camera", "batch"})

    def __init__(self, world: World) -> None:
        object.__setattr__(self, "_world", world)

    def __getattr__(self, name: str) -> Any:
        if name in BlindWorld._allowed:
            return getattr(object.__getattribute__(self, "_world"), name)
        raise AssertionError(f"the corrected observer read world.{name}")


def _observer(err: float = 0.3) -> CorrectedObserver:
    # an exact contract for +-err errors on theta/10, d_L and d_F, enough to exercise C_J
    ppc = BoundedErrorContract(
        ("theta", "d_L", "d_F"),
        (0, 1, 2),
        (-err / 10, -err, -5 * err),
        (err / 10, err, 5 * err),
        n_samples=20,
        rng=make_rng(0),
    )
    corrector = RuntimeCorrector(ppc, load_invariant_set(), RiskFunction.paper())
    return CorrectedObserver(LearnedObserver(load_perception()), corrector)


def test_the_corrected_observer_never_reads_the_true_state() -> None:
    world = World(select_scenarios(["T1-W6-C1", "T3-W2-C3"]))
    world.reset(0)
    obs = _observer()
    obs.reset(world.batch)
    ctrl = make_batch_controller(["C1", "C3"])
    mem = ctrl.init_memory(world.batch, world.set_speed)
    for step in range(3):
        v_e = world.ego_speed
        y_hat, _ = obs.observe(BlindWorld(world), False)  # type: ignore[arg-type]
        rec = obs.step_record()
        # context columns: odometry speed, and the controller's lead-speed estimate so far
        np.testing.assert_array_equal(rec["x_hat"][:, V_E], v_e)
        np.testing.assert_array_equal(rec["x_hat"][:, V_F], v_e if step == 0 else mem.lead_speed)
        u, mem = ctrl.act(y_hat, world.ego_speed, mem, world.dt)
        obs.after_control(u, mem, world.dt)
        world.step(u)
    assert rec["y_hat"].shape == (2, 3) and rec["set_lower"].shape == (2, 7)
    with pytest.raises(AssertionError, match=r"world\.x"):
        _ = BlindWorld(world).x


def test_a_corrected_run_records_the_set_and_its_diagnostics() -> None:
    scenarios = select_scenarios(["T1-W6-C2"])
    world = World(scenarios)
    log = run_closed_loop(world, make_batch_controller(["C2"]), _observer(), max_steps=40)
    for key in ("y_h", "y_hat", "x_hat", "set_lower", "set_upper", "fallback"):
        assert log.extras[key].shape[:2] == (40, 1)
    (row,) = results_from_log(scenarios, log, "corrected")
    # an exact +-0.3 m box around h's d_L is 0.6 m wide (plus the float tolerance)
    assert row.set_width_d_L == pytest.approx(0.6, abs=1e-6)
    assert row.set_width_d_F == pytest.approx(3.0, abs=1e-6)
    assert 0.0 <= row.set_coverage <= 1.0 and 0.0 <= row.fallback_rate <= 1.0
    # the diagnostics agree with a direct count over the log
    x = log.x[:-1, 0]
    lo, hi = log.extras["set_lower"][:, 0], log.extras["set_upper"][:, 0]
    cols = [THETA, D_L, D_F]
    inside = np.all((x[:, cols] >= lo[:, cols]) & (x[:, cols] <= hi[:, cols]), axis=1)
    assert row.set_coverage == pytest.approx(inside.mean())
    assert row.set_miss_last_1s == pytest.approx(1.0 - inside[-20:].mean())
    # C_J picked the riskiest d_L: the corrected d_L sits at a face of the box, not at h's value
    assert row.correction_d_L > 0.1


def test_other_observers_leave_the_set_columns_empty() -> None:
    from percorr.experiment.runner import PerfectObs

    scenarios = select_scenarios(["T3-W6-C1"])
    log = run_closed_loop(
        World(scenarios), make_batch_controller(["C1"]), PerfectObs(), max_steps=5
    )
    (row,) = results_from_log(scenarios, log, "perfect")
    assert all(np.isnan(getattr(row, c)) for c in SET_COLUMNS)


def test_the_same_seed_gives_the_same_corrected_run_bit_for_bit() -> None:
    scenarios = select_scenarios(["T2-W3-C1", "T1-W6-C3"])

    def run() -> dict[str, np.ndarray]:
        log = run_closed_loop(
            World(scenarios), make_batch_controller(["C1", "C3"]), _observer(), seed=3, max_steps=25
        )
        return {"x": log.x, "u": log.u, **log.extras}

    a, b = run(), run()
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])


class _FilteredContractSpy:
    """A contract of the filtered pipeline (its y columns say so) that records what it reads."""

    y_names = FILTERED_Y_COLUMNS

    def __init__(self, inner: BoundedErrorContract) -> None:
        self.inner = inner
        self.x_names = inner.x_names
        self.seen: list[np.ndarray] = []

    def predict_set(self, Y: np.ndarray, *, calibrated: bool = True) -> Any:
        self.seen.append(np.array(Y))
        return self.inner.predict_set(Y, calibrated=calibrated)


def test_a_filtered_contract_gets_the_lane_filter_and_its_features_never_the_truth() -> None:
    inner = _observer().corrector.contract
    spy = _FilteredContractSpy(inner)  # type: ignore[arg-type]
    perception = perception_for(LearnedObserver(load_perception()), spy.y_names)
    assert isinstance(perception, FilteredObserver)
    obs = CorrectedObserver(perception, RuntimeCorrector(spy, load_invariant_set()))  # type: ignore[arg-type]
    world = World(select_scenarios(["T1-W2-C1", "T3-W6-C2"]))
    world.reset(0)
    obs.reset(world.batch)
    ctrl = make_batch_controller(["C1", "C2"])
    mem = ctrl.init_memory(world.batch, world.set_speed)
    for _ in range(4):
        y_hat, _ = obs.observe(BlindWorld(world), False)  # type: ignore[arg-type]
        rec = obs.step_record()
        u, mem = ctrl.act(y_hat, world.ego_speed, mem, world.dt)
        obs.after_control(u, mem, world.dt)
        world.step(u)
    assert len(spy.seen) == 4 and spy.seen[-1].shape == (2, len(FILTERED_Y_COLUMNS))
    np.testing.assert_array_equal(spy.seen[-1][:, :3], rec["y_h"])  # the filtered y
    assert np.all(spy.seen[-1][:, 3:] > 0.0)  # the filter's std and noise
    # the filter was advanced with the applied controls: its chassis replay has moved on
    assert perception.lane_filter._pending is not None
