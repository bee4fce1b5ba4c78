"""Controllers C1-C3: construction, output ranges, memory purity, RSS trigger, batching."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from percorr.control import (
    CONTROLLERS,
    BatchController,
    ControllerMemory,
    KinematicParams,
    PurePursuitParams,
    RSSParams,
    StanleyParams,
    make_batch_controller,
    make_controller,
    rss_min_gap,
    select_memory,
)
from percorr.errors import ConfigError
from percorr.types import BRAKE, NO_LEAD_DISTANCE, STEER, THROTTLE

DT = 0.05


def _random_inputs(b: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    y = np.stack(
        [rng.uniform(-0.3, 0.3, b), rng.uniform(-1.5, 1.5, b), rng.uniform(6.0, 120.0, b)], axis=1
    )
    y[rng.random(b) < 0.3, 2] = NO_LEAD_DISTANCE
    return y, rng.uniform(0.0, 30.0, b)


def test_names_and_factory() -> None:
    assert CONTROLLERS == ("C1", "C2", "C3")
    kinds = {"C1": PurePursuitParams, "C2": StanleyParams, "C3": KinematicParams}
    for name in CONTROLLERS:
        c = make_controller(name)
        assert c.name == name and isinstance(c.lateral, kinds[name])
    assert make_controller(" c2 ").name == "C2"
    c = make_controller("C1", l_max=15.0, set_speed=18.0, vehicle_length=4.0)
    assert c.lateral.l_max == 15.0 and c.params.set_speed == 18.0
    assert c.params.vehicle_length == 4.0
    assert make_controller("C3", lateral=KinematicParams(preview=30.0)).lateral.preview == 30.0


@pytest.mark.parametrize(
    "call",
    [
        lambda: make_controller("C4"),
        lambda: make_controller("C1", preview=20.0),  # C3's option
        lambda: make_controller("C1", bogus=1),
        lambda: make_controller("C2", lateral=PurePursuitParams()),
        lambda: make_controller("C1", lateral=PurePursuitParams(), l_max=3.0),
        lambda: make_controller("C1", wheelbase=-1.0),
        lambda: make_controller("C1", set_speed=float("nan")),
        lambda: make_batch_controller(["C1", "C9"]),
        lambda: make_batch_controller(["C1"], nope=2),
    ],
)
def test_bad_configuration_raises_config_error(call) -> None:
    with pytest.raises(ConfigError):
        call()


@pytest.mark.parametrize("name", CONTROLLERS)
def test_outputs_in_range_and_finite(name: str) -> None:
    c = make_controller(name)
    y, v = _random_inputs(200, 1)
    mem = c.init_memory(200)
    for _ in range(5):
        u, mem = c.act(y, v, mem, DT)
        assert u.shape == (200, 3) and u.dtype == np.float64
        assert np.all(np.isfinite(u))
        assert np.all((u[:, THROTTLE] >= 0) & (u[:, THROTTLE] <= 1))
        assert np.all((u[:, BRAKE] >= 0) & (u[:, BRAKE] <= 1))
        assert np.all((u[:, STEER] >= -1) & (u[:, STEER] <= 1))
        assert np.all(u[:, THROTTLE] * u[:, BRAKE] == 0.0)


@pytest.mark.parametrize("name", CONTROLLERS)
def test_no_nan_without_lead_and_at_standstill(name: str) -> None:
    c = make_controller(name)
    y = np.array(
        [
            [0.0, 0.0, NO_LEAD_DISTANCE],
            [np.pi, 1.0, NO_LEAD_DISTANCE],
            [0.0, 0.0, 4.79],  # touching the lead
            [0.0, 0.0, 1.0],  # overlapping (negative bumper gap)
        ]
    )
    mem = c.init_memory(4)
    for _ in range(3):
        u, mem = c.act(y, np.zeros(4), mem, DT)
        assert np.all(np.isfinite(u))
        for f in dataclasses.fields(mem):
            assert np.all(np.isfinite(getattr(mem, f.name))), f.name
    assert u[2, BRAKE] > 0 and u[3, BRAKE] > 0 and u[2, THROTTLE] == 0  # held at standstill
    assert u[0, THROTTLE] > 0  # no lead: cruise away from standstill


@pytest.mark.parametrize("name", CONTROLLERS)
def test_act_is_pure_and_deterministic(name: str) -> None:
    c = make_controller(name)
    y, v = _random_inputs(30, 2)
    mem = c.init_memory(30)
    _, mem = c.act(y, v, mem, DT)
    before = {f.name: getattr(mem, f.name).copy() for f in dataclasses.fields(mem)}
    y_copy, v_copy = y.copy(), v.copy()
    u1, m1 = c.act(y, v, mem, DT)
    u2, m2 = c.act(y, v, mem, DT)
    np.testing.assert_array_equal(u1, u2)
    for f in dataclasses.fields(mem):
        np.testing.assert_array_equal(getattr(mem, f.name), before[f.name])
        np.testing.assert_array_equal(getattr(m1, f.name), getattr(m2, f.name))
    np.testing.assert_array_equal(y, y_copy)
    np.testing.assert_array_equal(v, v_copy)
    with pytest.raises(ValueError):
        mem.speed_integral[0] = 1.0  # memory arrays are read-only


def test_memory_validation_and_select() -> None:
    mem = ControllerMemory.initial(5, np.arange(5.0))
    assert mem.batch == 5 and not mem.lead_tracked.any()
    sub = select_memory(mem, np.array([4, 1]))
    np.testing.assert_array_equal(sub.set_speed, [4.0, 1.0])
    assert select_memory(mem, slice(1, 3)).batch == 2
    assert select_memory(mem, np.arange(5) % 2 == 0).batch == 3
    assert select_memory(mem, 2).batch == 1
    with pytest.raises(ConfigError):
        dataclasses.replace(mem, steps=np.zeros(4, dtype=np.int64))
    with pytest.raises(ConfigError):
        ControllerMemory.initial(3, -1.0)


def test_input_shapes_checked() -> None:
    c = make_controller("C1")
    mem = c.init_memory(2)
    with pytest.raises(ConfigError):
        c.act(np.zeros((3, 3)), np.zeros(3), mem, DT)
    with pytest.raises(ConfigError):
        c.act(np.zeros((2, 3)), np.zeros(2), mem, 0.0)


def _tracked_memory(c, v_e: float, v_f: float, d_f: float) -> ControllerMemory:
    """Memory of a controller that has tracked a lead at v_f for a while."""
    mem = c.init_memory(1)
    return dataclasses.replace(
        mem,
        prev_speed=np.array([v_e]),
        prev_d_f=np.array([d_f - (v_f - v_e) * DT]),
        lead_speed=np.array([v_f]),
        lead_age=np.array([10]),
        steps=np.array([10]),
    )


@pytest.mark.parametrize("name", CONTROLLERS)
def test_rss_brake_triggers_exactly_below_min_gap(name: str) -> None:
    c = make_controller(name, gap_margin=0.0)
    v_e, v_f = 20.0, 15.0
    d_min = float(rss_min_gap(v_e, v_f, RSSParams()))  # 76.71875 m bumper to bumper
    assert d_min == pytest.approx(20 + 1.75 + 23.5**2 / 8 - 15**2 / 16)
    brake_floor = 4.0 / 8.5
    for offset, triggered in ((1e-6, False), (-1e-6, True)):
        d_f = d_min + 4.79 + offset  # centre to centre
        mem = _tracked_memory(c, v_e, v_f, d_f)
        u, new = c.act(np.array([[0.0, 0.0, d_f]]), np.array([v_e]), mem, DT)
        assert new.lead_speed[0] == pytest.approx(v_f)
        if triggered:
            assert u[0, BRAKE] >= brake_floor - 1e-12 and u[0, THROTTLE] == 0.0
            assert new.speed_integral[0] == 0.0  # PID integral frozen during RSS braking
        else:
            assert u[0, BRAKE] < 1e-4  # the PID alone: target speed = 20 m/s = ego speed


def test_cruise_tracks_per_row_set_speed() -> None:
    c = make_controller("C2")
    mem = c.init_memory(3, set_speed=np.array([10.0, 20.0, 30.0]))
    y = np.tile([0.0, 0.0, NO_LEAD_DISTANCE], (3, 1))
    u, _ = c.act(y, np.full(3, 20.0), mem, DT)
    assert u[0, BRAKE] > 0 and u[0, THROTTLE] == 0
    assert u[1, BRAKE] == 0 and u[1, THROTTLE] == 0
    assert u[2, THROTTLE] > 0 and u[2, BRAKE] == 0


def test_batch_controller_matches_separate_controllers() -> None:
    tags = ["C1", "C3", "C2", "C1", "C2", "C3", "C3"]
    batch = make_batch_controller(tags, set_speed=18.0)
    assert isinstance(batch, BatchController)
    y, v = _random_inputs(len(tags), 5)
    mem = batch.init_memory(len(tags))
    np.testing.assert_array_equal(mem.set_speed, 18.0)
    singles = {n: make_controller(n, set_speed=18.0) for n in CONTROLLERS}
    single_mem = {n: singles[n].init_memory(tags.count(n)) for n in CONTROLLERS}
    rows = {n: np.array([i for i, t in enumerate(tags) if t == n]) for n in CONTROLLERS}
    for _ in range(4):
        u, mem = batch.act(y, v, mem, DT)
        for n in CONTROLLERS:
            u_n, single_mem[n] = singles[n].act(y[rows[n]], v[rows[n]], single_mem[n], DT)
            np.testing.assert_array_equal(u[rows[n]], u_n)
            for f in dataclasses.fields(mem):
                np.testing.assert_array_equal(
                    getattr(mem, f.name)[rows[n]], getattr(single_mem[n], f.name)
                )
        y = y + 0.01
    with pytest.raises(ConfigError):
        batch.init_memory(3)
    per_row = batch.init_memory(len(tags), set_speed=np.arange(7.0))
    np.testing.assert_array_equal(per_row.set_speed, np.arange(7.0))


def test_batch_controller_applies_law_specific_overrides() -> None:
    batch = make_batch_controller(["C1", "C2", "C3"], l_max=12.0, k=2.0, preview=30.0)
    assert batch.controllers["C1"].lateral.l_max == 12.0  # type: ignore[attr-defined]
    assert batch.controllers["C2"].lateral.k == 2.0  # type: ignore[attr-defined]
    assert batch.controllers["C3"].lateral.preview == 30.0  # type: ignore[attr-defined]
