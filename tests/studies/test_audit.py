"""The Definition 2 audit."""

from __future__ import annotations

import numpy as np

from percorr.experiment.invariant_set import WorldStepper, one_step, sample_in_set
from percorr.rng import make_rng
from percorr.runtime.invariant import load_invariant_set
from percorr.studies.audit import _controls, audit_risk, audit_table, step_with

R = load_invariant_set()


def test_stepping_with_the_controllers_own_controls_is_one_step():
    rng = make_rng(0)
    x = sample_in_set(R, 64, rng)
    x[:, 0] = rng.uniform(0.0, 300.0, 64)
    x[:, 1] = x[:, 0] + x[:, 6]
    acc = rng.uniform(-8.0, 3.5, 64)
    integral = rng.uniform(-10.0, 10.0, 64)
    stepper = WorldStepper()
    u = _controls(x, "C2", "T2", integral, stepper)
    ours = step_with(x, u, "C2", "T2", acc, integral, stepper, 30.0)
    ref = one_step(x, "C2", "T2", lead_accel=acc, integral=integral, v_f_max=30.0, stepper=stepper)
    np.testing.assert_allclose(ours, ref, atol=1e-12)


def test_audit_on_the_edge_of_r_finds_the_papers_violations_and_none_for_robust():
    rows = audit_risk(R, pairs=400, seed=0, kinds=("edge",), controllers=("C1",))
    by = {r.choice: r for r in rows}
    assert set(by) == {"paper", "value", "channelwise", "robust"}
    for r in rows:
        assert r.violations <= r.premise <= r.n == 400
        assert r.lateral_exits + r.gap_exits >= r.violations
        assert r.ci_low <= r.rate <= r.ci_high
    assert by["paper"].violations > 0  # the d_L term picks, the gap pays
    assert by["paper"].gap_exits > 0
    # robust: the corrector's own control for each pair's set; it flags the pairs no command
    # saves (outside its guarantee) and keeps both states of every other pair in R
    assert by["robust"].violations == 0
    assert by["robust"].premise + by["robust"].flagged == 400 == by["robust"].n
    assert 0 < by["robust"].flagged < 0.2 * 400
    text = audit_table(rows)
    assert text.count("\n") == 2 + len(rows)
