"""The robust choice of control: no change when nothing is at stake, braking for the set's
worst gap, and the flagged safe action."""

from __future__ import annotations

import numpy as np
import pytest

from percorr.contracts import SampleSet
from percorr.control import make_batch_controller
from percorr.errors import ConfigError
from percorr.experiment.loops import RobustController, RobustStep
from percorr.runtime.invariant import load_invariant_set
from percorr.runtime.motion import ChassisTracker
from percorr.runtime.robust import RobustChoice, RobustConfig, RobustCorrector
from percorr.sim.vehicle import Chassis
from percorr.types import BRAKE, STEER, THROTTLE

R = load_invariant_set()
NAMES = ("theta", "d_L", "d_F")


def _make(base, v0: float, config: RobustConfig) -> RobustController:
    tracker = ChassisTracker(Chassis())
    tracker.reset(np.full(len(base.names), v0))
    return RobustController(base, RobustCorrector(R, tracker, config), RobustStep())


def _controller(b: int) -> RobustController:
    base = make_batch_controller(["C1", "C2", "C3"][:b] * (b // 3 or 1))
    return _make(base, 15.0, RobustConfig(lattice=4))


class _Prepared:
    """The observer's part of a step: the set, the lead speed and the nominal observation."""

    def __init__(self, ctrl: RobustController) -> None:
        self.ctrl = ctrl
        self.pending: tuple = ()

    def prepare(self, pset: SampleSet, v_f: np.ndarray, nominal: np.ndarray | None = None):
        if self.ctrl.corrector.config.nominal in ("paper", "paper_lateral") and nominal is None:
            raise ConfigError(f"nominal={self.ctrl.corrector.config.nominal!r} needs it")
        self.pending = (pset, np.asarray(v_f, dtype=float), nominal)

    def act(self, y, v_e, mem, dt):
        pset, v_f, nominal = self.pending
        shared = self.ctrl.shared
        shared.candidates = self.ctrl.corrector.candidates(pset, y, v_e, v_f, nominal)
        shared.lead_speed = v_f
        return self.ctrl.act(y, v_e, mem, dt)

    @property
    def choice(self) -> RobustChoice:
        assert self.ctrl.shared.choice is not None
        return self.ctrl.shared.choice

    def __getattr__(self, name: str):
        return getattr(self.ctrl, name)


def _set(lo: np.ndarray, hi: np.ndarray) -> SampleSet:
    s = np.repeat(0.5 * (lo + hi)[:, None, :], 3, axis=1)
    return SampleSet(s, lo, hi, NAMES, np.ones(3), 0.0, True)


def test_a_tight_set_deep_inside_r_leaves_the_command_unchanged():
    ctrl = _Prepared(_controller(3))
    y = np.array([[0.01, 0.2, 60.0], [-0.02, -0.3, 70.0], [0.0, 0.0, 80.0]])
    ctrl.prepare(
        _set(y - np.array([0.005, 0.05, 1.0]), y + np.array([0.005, 0.05, 1.0])), np.full(3, 15.0)
    )
    v_e = np.full(3, 15.0)
    mem = ctrl.init_memory(3, 20.0)
    u, new = ctrl.act(y, v_e, mem, 0.05)
    u_nom, _ = ctrl.base.act(y, v_e, mem, 0.05)
    np.testing.assert_allclose(u, u_nom)
    assert not ctrl.choice.safe_action.any()
    np.testing.assert_allclose(new.prev_delta, -u[:, STEER] * ctrl._max_steer)


def test_a_set_reaching_the_gap_boundary_brakes_for_its_worst_gap():
    ctrl = _Prepared(_controller(3))
    v_e, v_f = np.full(3, 15.0), np.full(3, 5.0)
    need = R.vehicle_length + R.required_gap(v_e, v_f)
    y = np.column_stack([np.zeros(3), np.zeros(3), need + 6.0])
    lo = y - np.array([0.01, 0.1, 8.0])  # the set reaches 2 m below R_long's edge
    hi = y + np.array([0.01, 0.1, 2.0])
    ctrl.prepare(_set(lo, hi), v_f)
    mem = ctrl.init_memory(3, 20.0)
    mem_nom = mem
    u, _ = ctrl.act(y, v_e, mem, 0.05)
    u_nom, _ = ctrl.base.act(y, v_e, mem_nom, 0.05)
    assert np.all(u[:, BRAKE] >= u_nom[:, BRAKE]) and np.all(u[:, BRAKE] > 0.0)
    assert np.all(u[:, THROTTLE] == 0.0)
    # the controller told about the worst gap brakes harder than on h's own reading
    assert np.any(u[:, BRAKE] > u_nom[:, BRAKE])


def test_a_set_entirely_too_close_gets_full_brake_flagged():
    ctrl = _Prepared(_controller(3))
    v_e, v_f = np.full(3, 20.0), np.full(3, 0.0)
    need = R.vehicle_length + R.required_gap(v_e, v_f)
    y = np.column_stack([np.zeros(3), np.zeros(3), need - 10.0])
    ctrl.prepare(_set(y - np.array([0.01, 0.1, 1.0]), y + np.array([0.01, 0.1, 1.0])), v_f)
    u, _ = ctrl.act(y, v_e, ctrl.init_memory(3, 20.0), 0.05)
    np.testing.assert_array_equal(u[:, BRAKE], 1.0)
    assert ctrl.choice.safe_gap.all() and ctrl.choice.safe_action.all()


def test_a_set_spanning_both_lane_edges_gets_the_flagged_max_min_steering():
    ctrl = _Prepared(_make(make_batch_controller(["C1", "C2", "C3"]), 20.0, RobustConfig(2)))
    # headings at which d_L = +-1.55 m is just inside R_lat while pointing outwards
    th = np.linspace(0.0, 0.4, 4001)
    ok = R.lateral(np.full(th.size, 1.55), th) <= R.lateral_level - 1e-3
    t_star = float(th[ok].max())
    lo = np.array([[-t_star, -1.55, 79.0]] * 3)
    hi = np.array([[t_star, 1.55, 81.0]] * 3)
    y = np.array([[0.0, 0.0, 80.0]] * 3)
    ctrl.prepare(_set(lo, hi), np.full(3, 20.0))
    u, _ = ctrl.act(y, np.full(3, 20.0), ctrl.init_memory(3, 20.0), 0.05)
    # both outward corners lie in R, and they need opposite steering: no command keeps both
    assert ctrl.choice.safe_lateral.all()
    assert np.all(np.abs(u[:, STEER]) < 0.2)  # the max-min command is a compromise


def test_paper_lateral_nominal_takes_the_paper_lateral_columns_and_h_gap():
    """With a tight set deep inside R nothing is at stake, so the command is the controller's on
    the nominal observation: theta, d_L from the paper's choice, d_F from h (inside the set)."""
    base = make_batch_controller(["C1", "C2", "C3"])
    ctrl = _Prepared(_make(base, 15.0, RobustConfig(lattice=4, nominal="paper_lateral")))
    y = np.array([[0.01, 0.2, 60.0], [-0.02, -0.3, 70.0], [0.0, 0.0, 80.0]])
    half = np.array([0.01, 0.1, 1.0])
    paper = y + np.array([0.005, 0.05, -0.9])  # another point of the set
    v_e = np.full(3, 15.0)
    mem = ctrl.init_memory(3, 20.0)
    with pytest.raises(ConfigError, match="paper_lateral"):
        ctrl.prepare(_set(y - half, y + half), v_e)
    ctrl.prepare(_set(y - half, y + half), v_e, paper)
    u, _ = ctrl.act(y, v_e, mem, 0.05)
    expected = np.column_stack([paper[:, 0], paper[:, 1], y[:, 2]])
    u_nom, _ = base.act(expected, v_e, mem, 0.05)
    np.testing.assert_allclose(u, u_nom)
    np.testing.assert_allclose(ctrl.choice.y_hat, expected)
