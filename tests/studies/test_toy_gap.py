"""Theorem 1 on a system whose perception contract is exact (percorr.studies.toy_gap)."""

import numpy as np
import pytest

from percorr.contracts import BoundedErrorContract, conformance
from percorr.rng import make_rng
from percorr.studies.toy_gap import ADVERSARY_KINDS, Adversaries, GapSystem, observe_exact, simulate
from percorr.types import D_F, V_F

SYSTEM = GapSystem()
RUNS, STEPS = 1050, 300


@pytest.fixture(scope="module")
def runs():
    rng = make_rng(2024)
    x0 = SYSTEM.initial_states(RUNS, rng)
    adv = Adversaries.random(RUNS, STEPS, rng)
    corrected = simulate(SYSTEM, x0, adv, STEPS, SYSTEM.corrector(SYSTEM.exact_contract(100, rng)))
    plain = simulate(SYSTEM, x0, adv, STEPS)
    return adv, corrected, plain


def test_corrected_system_never_leaves_r_under_any_adversary(runs):
    adv, corrected, _ = runs
    assert len(set(adv.kind.tolist())) == len(ADVERSARY_KINDS)
    assert not corrected.left_r.any()
    assert corrected.min_gap.min() >= SYSTEM.d_safe
    assert corrected.fallback_steps.sum() == 0  # the true state is always a candidate in R


def test_uncorrected_system_leaves_r_and_collides(runs):
    adv, _, plain = runs
    assert plain.left_r.mean() > 0.5
    farther = adv.kind == ADVERSARY_KINDS.index("farther")
    # constant +e pushes the gap to the fixed point d_safe - e = 4.5 m < W: a collision
    assert plain.left_r[farther].all() and plain.collided[farther].all()
    np.testing.assert_allclose(
        plain.min_gap[farther].max(), SYSTEM.d_safe - SYSTEM.error_bound, atol=1e-6
    )


def test_exact_contract_conforms_and_is_tight():
    rng = make_rng(1)
    x = SYSTEM.initial_states(5000, rng)
    e = SYSTEM.error_bound * (2 * rng.random(5000) - 1)
    y = observe_exact(x)
    y[:, 2] += e
    c = BoundedErrorContract(("d_F",), (2,), (-3.5,), (3.5,), 10, rng)
    pset = c.predict_set(y)
    assert conformance(pset, x[:, [D_F]]).coverage == 1.0
    np.testing.assert_allclose(pset.widths()[:, 0], 7.0, atol=1e-6)


def test_assumption_1_and_the_risk_definition_hold_on_the_system():
    """g with h* keeps R invariant; J(x1) >= J(x2) and u keeping x1 in R keeps x2 in R."""
    rng = make_rng(3)
    n = 20000
    v_lead = 5.0 + 20.0 * rng.random()
    x = SYSTEM.initial_states(n, rng)
    x[:, V_F] = v_lead
    nxt = SYSTEM.step(x, SYSTEM.controller(observe_exact(x), x[:, V_F]))
    assert (nxt[:, D_F] >= SYSTEM.d_safe).all()
    # pairs of safe states (same lead speed: a constant of the system) and random controls
    x1 = x.copy()
    x2 = x[rng.permutation(n)]
    x1[:, D_F] = SYSTEM.vehicle_length + 60.0 * rng.random(n)
    x2[:, D_F] = SYSTEM.vehicle_length + 60.0 * rng.random(n)
    u = SYSTEM.v_max * rng.random(n)
    risk = SYSTEM.risk()
    riskier = risk(x1) >= risk(x2)
    keeps1 = SYSTEM.step(x1, u)[:, D_F] >= SYSTEM.d_safe
    keeps2 = SYSTEM.step(x2, u)[:, D_F] >= SYSTEM.d_safe
    premise = riskier & keeps1
    assert premise.sum() > 1000
    assert keeps2[premise].all()
