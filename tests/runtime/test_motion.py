"""The car's own motion: the replayed chassis, and boxes moved through one step."""

from __future__ import annotations

import numpy as np

from percorr.control import make_batch_controller
from percorr.experiment.grid import select_scenarios
from percorr.perception.perfect import perfect_observer
from percorr.rng import make_rng
from percorr.runtime.motion import ChassisTracker, MotionBounds, propagate_box
from percorr.sim.vehicle import Chassis
from percorr.sim.world import World
from percorr.types import D_F, D_L, STEER, THETA

NAMES = ["T1-W6-C1", "T2-W6-C2", "T3-W6-C3"]


def _drive(steps: int, seed: int):
    """h* with C1-C3 plus a steering disturbance on the grid's lead profile (it brakes hard)."""
    world = World(select_scenarios(NAMES))
    world.reset(0)
    ctrl = make_batch_controller(["C1", "C2", "C3"])
    mem = ctrl.init_memory(world.batch, world.set_speed)
    rng = make_rng(seed)
    xs, us, egos = [world.x], [], [world.ego.copy()]
    for _ in range(steps):
        u, mem = ctrl.act(perfect_observer(world.x), world.ego_speed, mem, world.dt)
        u[:, STEER] = np.clip(u[:, STEER] + 0.08 * rng.standard_normal(world.batch), -1, 1)
        world.step(u)
        xs.append(world.x)
        us.append(u)
        egos.append(world.ego.copy())
    return np.stack(xs), np.stack(us), np.stack(egos), world


def test_the_tracker_replays_the_worlds_yaw_and_displacement():
    xs, us, egos, world = _drive(200, 0)
    tracker = ChassisTracker(Chassis(dt=world.dt))
    tracker.reset(xs[0, :, 2])
    for t in range(us.shape[0]):
        dx, dy, dpsi = tracker.displacement(us[t])
        tracker.advance(us[t])
        e0, e1 = egos[t], egos[t + 1]
        c, s = np.cos(e0[:, 2]), np.sin(e0[:, 2])
        wx, wy = e1[:, 0] - e0[:, 0], e1[:, 1] - e0[:, 1]
        np.testing.assert_allclose(dpsi, e1[:, 2] - e0[:, 2], atol=1e-12)
        np.testing.assert_allclose(dx, c * wx + s * wy, atol=1e-9)
        np.testing.assert_allclose(dy, -s * wx + c * wy, atol=1e-9)


def test_a_propagated_point_box_contains_the_true_next_state():
    xs, us, _, world = _drive(400, 1)
    tracker = ChassisTracker(Chassis(dt=world.dt))
    tracker.reset(xs[0, :, 2])
    cols = [THETA, D_L, D_F]
    worst = 0.0
    for t in range(us.shape[0]):
        dx, dy, dpsi = tracker.displacement(us[t])
        tracker.advance(us[t])
        box = xs[t][:, cols]
        lo, hi = propagate_box(box, box, dx, dy, dpsi, world.dt, MotionBounds())
        nxt = xs[t + 1][:, cols]
        assert np.all(nxt >= lo) and np.all(nxt <= hi), t
        worst = max(worst, float(np.max(hi[:, :2] - lo[:, :2])))
    # the curvature bound makes the box grow by at most ~2 kappa_max * travel per step
    assert worst < 0.05
