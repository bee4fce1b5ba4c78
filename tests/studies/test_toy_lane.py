"""Theorem 1 on lane keeping with car following (percorr.studies.toy_lane)."""

from __future__ import annotations

import numpy as np
import pytest

from percorr.rng import make_rng
from percorr.studies.toy_lane import (
    ADVERSARY_KINDS,
    LaneAdversaries,
    LaneSystem,
    _clip_polygon,
    _polygon,
    lane_policy,
    simulate_lane,
)
from percorr.types import D_F, D_L, THETA

SYSTEM = LaneSystem()
RUNS, STEPS = 140, 120  # 20 runs per adversary kind


@pytest.fixture(scope="module")
def setup():
    rng = make_rng(7)
    x0 = SYSTEM.initial_states(RUNS, rng)
    adv = LaneAdversaries.random(RUNS, STEPS, rng)
    contract = SYSTEM.exact_contract(100, rng)
    return x0, adv, contract


def test_r_is_invariant_under_perfect_perception_and_inside_the_lane():
    chk = SYSTEM.check(20_000, make_rng(0))
    assert chk["max_next_level"] <= 1.0
    assert chk["max_curvature_needed"] < SYSTEM.c_max  # saturation never acts inside R
    # the ellipse's widest |d_L| is d_limit < L/2
    assert np.sqrt(np.linalg.inv(SYSTEM.lyapunov)[0, 0]) == pytest.approx(SYSTEM.d_limit)


def test_the_clipped_polygon_holds_every_point_of_box_and_r():
    rng = make_rng(1)
    b = 200
    centre = SYSTEM.initial_states(b, rng)[:, [D_L, THETA]]
    half = np.array([0.4, 0.05])
    lo, hi = centre - half, centre + half
    pts, ok = _clip_polygon(_polygon(SYSTEM, 32, circumscribed=True), lo, hi)
    # random points of box ∩ R: any linear function is no larger than at some vertex
    z = lo[:, None] + rng.random((b, 500, 2)) * (hi - lo)[:, None]
    p = SYSTEM.lyapunov
    inside = np.einsum("bmi,ij,bmj->bm", z, p, z) <= 1.0
    w = rng.standard_normal((b, 2))
    f_pts = np.where(inside, np.einsum("bmi,bi->bm", z, w), -np.inf).max(axis=1)
    f_vert = np.where(ok, np.einsum("bmi,bi->bm", pts, w), -np.inf).max(axis=1)
    assert np.all(f_vert >= f_pts - 1e-12)


def test_robust_never_leaves_r_with_the_exact_contract(setup):
    x0, adv, contract = setup
    res = simulate_lane(SYSTEM, x0, adv, STEPS, lane_policy(SYSTEM, "robust", contract))
    assert len(set(adv.kind.tolist())) == len(ADVERSARY_KINDS)
    assert not res.left_r.any()
    assert res.flagged_steps.sum() == 0


def test_h_alone_and_the_papers_j_leave_r(setup):
    x0, adv, contract = setup
    plain = simulate_lane(SYSTEM, x0, adv, STEPS, lane_policy(SYSTEM, "none", contract))
    paper = simulate_lane(SYSTEM, x0, adv, STEPS, lane_policy(SYSTEM, "paper", contract))
    assert plain.left_r.mean() > 0.5
    assert paper.left_r.mean() > 0.5
    assert paper.left_lat.mean() > 0.3  # the d_L term ignores theta: lateral exits


def test_channelwise_keeps_the_gap_where_a_scalar_choice_does_not(setup):
    x0, adv, contract = setup
    value = simulate_lane(SYSTEM, x0, adv, STEPS, lane_policy(SYSTEM, "value_dense", contract))
    chan = simulate_lane(SYSTEM, x0, adv, STEPS, lane_policy(SYSTEM, "channelwise", contract))
    assert not chan.left_gap.any()
    assert value.left_gap.mean() > 0.3
    assert not chan.collided.any()


def test_states_start_inside_r():
    x = SYSTEM.initial_states(1000, make_rng(3))
    assert SYSTEM.contains(x).all()
    assert (x[:, D_F] >= SYSTEM.d_safe).all()
