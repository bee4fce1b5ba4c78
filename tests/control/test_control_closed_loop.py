"""Closed loops against plants written here (not the project's vehicle module).

Lateral: kinematic bicycle in the lane frame, ``d' = v sin(theta)``,
``theta' = v tan(delta) / L - v kappa``, integrated with RK4 sub-steps under a zero-order hold.
Longitudinal: point mass ``v' = max_accel * throttle - max_brake_decel * brake``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from percorr.control import (
    CONTROLLERS,
    CurvatureEstimatorParams,
    RSSParams,
    make_batch_controller,
    make_controller,
    rss_min_gap,
)
from percorr.types import BRAKE, NO_LEAD_DISTANCE, STEER, THROTTLE

DT = 0.05
L = 2.875
MAX_STEER = 1.2217
LENGTH = 4.79


def _lane_rhs(d, theta, delta, v, kappa):
    return v * np.sin(theta), v * np.tan(delta) / L - v * kappa


def _lane_step(d, theta, delta, v, kappa, substeps: int = 5):
    h = DT / substeps
    for _ in range(substeps):
        k1 = _lane_rhs(d, theta, delta, v, kappa)
        k2 = _lane_rhs(d + 0.5 * h * k1[0], theta + 0.5 * h * k1[1], delta, v, kappa)
        k3 = _lane_rhs(d + 0.5 * h * k2[0], theta + 0.5 * h * k2[1], delta, v, kappa)
        k4 = _lane_rhs(d + h * k3[0], theta + h * k3[1], delta, v, kappa)
        d = d + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        theta = theta + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    return d, theta


def _lane_keeping(controller, kappa: float, seconds: float, v: float = 20.0):
    """Offsets (T, 3) for C1..C3 (one row each) from d = 1 m, theta = 0.05 rad at speed v."""
    d, theta = np.full(3, 1.0), np.full(3, 0.05)
    speed = np.full(3, v)
    mem = controller.init_memory(3, set_speed=v)
    trace = []
    for _ in range(round(seconds / DT)):
        y = np.stack([theta, d, np.full(3, NO_LEAD_DISTANCE)], axis=1)
        u, mem = controller.act(y, speed, mem, DT)
        d, theta = _lane_step(d, theta, -u[:, STEER] * MAX_STEER, speed, kappa)
        trace.append(d)
    return np.array(trace)


@pytest.mark.parametrize("kappa", [0.0, 1 / 130, -1 / 130])
def test_lane_keeping_from_offset(kappa: float) -> None:
    trace = _lane_keeping(make_batch_controller(list(CONTROLLERS)), kappa, 30.0)
    assert np.all(np.abs(trace) < 1.75)  # never leaves the lane
    after = trace[round(5.0 / DT) :]  # after the initial transient
    assert np.all(np.abs(after) < 0.5)
    assert np.all(np.abs(trace[-1]) < 0.01)  # the curvature estimate removes the arc offset


def test_arc_offsets_without_curvature_estimate_match_closed_forms() -> None:
    # Steady state on an arc: theta = 0 and tan(delta) = L kappa, solved per law.
    kappa, v = 1 / 130, 20.0
    off = CurvatureEstimatorParams(enabled=False)
    ctrl = make_batch_controller(list(CONTROLLERS), curvature=off)
    trace = _lane_keeping(ctrl, kappa, 40.0, v)
    l_d = 0.35 * v + 4.0
    want = [
        (-1.0 + math.sqrt(1.0 - (kappa * l_d) ** 2)) / kappa,  # pure pursuit: chord geometry
        -L * kappa * (1.0 + v) / 1.0,  # Stanley: -k d / (k_soft + v) = L kappa
        -kappa * 22.0**2 / 6.0,  # kinematic cubic: -6 d / l^2 = kappa
    ]
    np.testing.assert_allclose(trace[-1], want, atol=1e-4)


def _closed_map(controller, v: float, z: np.ndarray) -> np.ndarray:
    """One closed-loop step of (d, theta, curvature, prev_theta, prev_delta) rows, straight lane."""
    n = z.shape[0]
    mem = dataclasses.replace(
        controller.init_memory(n),
        curvature=z[:, 2],
        prev_theta=z[:, 3],
        prev_delta=z[:, 4],
        prev_speed=np.full(n, v),
        steps=np.ones(n, dtype=np.int64),
    )
    y = np.stack([z[:, 1], z[:, 0], np.full(n, NO_LEAD_DISTANCE)], axis=1)
    u, new = controller.act(y, np.full(n, v), mem, DT)
    d, theta = _lane_step(z[:, 0], z[:, 1], -u[:, STEER] * MAX_STEER, np.full(n, v), 0.0)
    return np.stack([d, theta, new.curvature, new.prev_theta, new.prev_delta], axis=1)


def _jacobian(controller, v: float, eps: float = 1e-7) -> np.ndarray:
    e = np.eye(5) * eps
    return ((_closed_map(controller, v, e) - _closed_map(controller, v, -e)) / (2 * eps)).T


def _gains(name: str, v: float) -> tuple[float, float]:
    """Closed-form linear steering gains (d delta/d d, d delta/d theta) of the default laws."""
    if name == "C1":
        l_d = 0.35 * v + 4.0
        return -2 * L / l_d**2, -2 * L / l_d
    if name == "C2":
        return -1.0 / (1.0 + v), -(0.5 + 1.44 / (1.0 + v))
    return -6 * L / 22.0**2, -4 * L / 22.0


@pytest.mark.parametrize("name", CONTROLLERS)
@pytest.mark.parametrize("v", [15.0, 20.0, 25.0])
def test_discrete_lane_keeping_is_stable_and_well_damped(name: str, v: float) -> None:
    # Linearised through act() on the kinematic lane model at dt = 0.05 s.
    off = make_controller(name, curvature=CurvatureEstimatorParams(enabled=False))
    jac = _jacobian(off, v)[:2, :2]
    # Independent zero-order-hold model: x = (d, theta), delta = g_d d + g_t theta.
    g_d, g_t = _gains(name, v)
    phi = np.array([[1.0, v * DT], [0.0, 1.0]])
    gamma = np.array([v**2 * DT**2 / (2 * L), v * DT / L])
    np.testing.assert_allclose(jac, phi + np.outer(gamma, [g_d, g_t]), atol=1e-6)
    z = np.linalg.eigvals(jac)
    assert np.max(np.abs(z)) < 0.95
    s = np.log(z.astype(complex)) / DT
    assert np.min(-s.real / np.abs(s)) > 0.6  # damping ratio of every mode
    # With the curvature estimate the poles are the same plus the filter's (1 - beta) and zeros.
    on = make_controller(name)
    z_on = np.sort_complex(np.linalg.eigvals(_jacobian(on, v)))
    beta = DT / (1.0 + DT)
    want = np.sort_complex(np.concatenate([z, [1 - beta, 0.0, 0.0]]))
    np.testing.assert_allclose(z_on, want, atol=1e-5)


def _follow(controller, v0: float, gap0: float, lead_speed, seconds: float):
    """Point-mass ego behind a lead with speed profile lead_speed(t); returns traces."""
    v, gap, v_lead = np.array([v0]), np.array([gap0]), np.array([lead_speed(0.0)])
    mem = controller.init_memory(1)
    p = controller.params
    out = []
    for k in range(round(seconds / DT)):
        y = np.array([[0.0, 0.0, gap[0] if gap[0] < 100.0 else NO_LEAD_DISTANCE]])
        u, mem = controller.act(y, v, mem, DT)
        acc = p.max_accel * u[:, THROTTLE] - p.max_brake_decel * u[:, BRAKE]
        v_new = np.maximum(v + DT * acc, 0.0)
        lead_new = np.array([lead_speed((k + 1) * DT)])
        gap = gap + DT * 0.5 * ((v_lead + lead_new) - (v + v_new))
        v, v_lead = v_new, lead_new
        out.append((v[0], v_lead[0], gap[0], u[0].copy()))
    return out


@pytest.mark.parametrize("name", CONTROLLERS)
def test_follows_constant_speed_lead_at_rss_gap_plus_margin(name: str) -> None:
    c = make_controller(name)
    out = _follow(c, 20.0, 95.0, lambda t: 15.0, 120.0)
    v, _, gap, _ = out[-1]
    want_gap = float(rss_min_gap(15.0, 15.0, RSSParams())) + 5.0 + LENGTH  # centre to centre
    assert v == pytest.approx(15.0, abs=0.02)
    assert gap == pytest.approx(want_gap, abs=0.2)
    assert min(g for _, _, g, _ in out) > want_gap - 1.0  # approaches without cutting in


@pytest.mark.parametrize("name", CONTROLLERS)
def test_hard_braking_lead_no_collision(name: str) -> None:
    c = make_controller(name)
    bumper = float(rss_min_gap(20.0, 20.0, RSSParams())) + 5.0  # steady following gap

    def lead(t: float) -> float:
        return 20.0 if t < 5.0 else max(0.0, 20.0 - 8.0 * (t - 5.0))  # a_brake_max to a stop

    out = _follow(c, 20.0, bumper + LENGTH, lead, 50.0)
    gaps = np.array([g for _, _, g, _ in out])
    assert gaps.min() > LENGTH + 1.0  # bumpers stay apart
    assert any(u[BRAKE] >= 4.0 / 8.5 for *_, u in out)  # RSS braking was used
    # Then it creeps up to the standstill gap rss_min_gap(0, 0) + margin and stays there.
    standstill = float(rss_min_gap(0.0, 0.0, RSSParams())) + 5.0 + LENGTH
    assert out[-1][0] < 0.01
    assert out[-1][2] == pytest.approx(standstill, abs=0.05)
