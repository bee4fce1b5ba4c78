"""The Definition 2 audit on hand-built pairs whose outcomes are known: exact counts for every
choice and every field.

R here is the shipped R's gap factor with a hand-built lateral factor ``|d_L| <= 1.003 m`` (near
that limit one step of steering decides, which the shipped R_lat, a worst case over every speed,
pedal and curvature, almost never lets happen in one step). Three kinds of pair, on the straight
T3 with C1, the PID integral at its upper clamp:

* ``gap``: one state off-centre (``d_L = 0.8 m``) with no lead in view, the other centred with
  its gap 0.3 m above R's edge, the lead braking at 8 m/s^2. The paper's ``J`` (its ``d_L`` term
  decides) picks the off-centre state; its action (cruise: no lead in view) lets the other leave
  R through the gap. ``value`` picks the gap state (its share of the way to the gap edge is about
  1), whose braking keeps both; ``channelwise`` steers for the off-centre state and brakes for
  the gap one; ``robust`` rejects the nominal pedals for the set's worst gap.
* ``premise``: both states at R's gap edge, the lead braking at 30 m/s^2, beyond the 8 m/s^2 R
  was computed for: each state's own action lets it leave R (Definition 2's premise fails for
  ``paper``, ``value`` and ``channelwise``); ``robust`` assumes 8 m/s^2 at most, is not flagged,
  and both states leave: a violation, through the gap.
* ``lateral``: the states at ``d_L = +-1 m`` heading out of the lane (``theta = +-0.06 rad``,
  10 m/s), 3 mm inside R_lat: each one's own steering keeps it, the other's lets it leave, so
  whichever is picked the other leaves through R_lat; ``robust`` finds no command for both and
  is flagged.

Each kind appears twice, the second time with the states swapped, so that every choice picks
both the first and the second state of a pair.
"""

from __future__ import annotations

import numpy as np
import pytest

from percorr.contracts import clopper_pearson
from percorr.control import make_controller
from percorr.experiment.invariant_set import WorldStepper
from percorr.runtime.invariant import GridInvariantSet, load_invariant_set
from percorr.studies.audit import (
    AUDIT_CHOICES,
    AuditRow,
    _controls,
    audit_pairs,
    audit_table,
    step_with,
)
from percorr.types import D_F, D_L, P_E, P_F, STATE_DIM, THETA, V_E, V_F

SHIPPED = load_invariant_set()
W = SHIPPED.vehicle_length
I_MAX = make_controller("C1").params.pid.integral_limit
D_LIM = 1.003  # [m]


def _hand_set() -> GridInvariantSet:
    """R with the shipped R's gap factor and the lateral factor ``|d_L| <= D_LIM`` (the table
    ``|d_L|``, exact between nodes): one step of steering decides it near the offset limit,
    where the shipped R_lat, a worst case over every speed, is rarely left in one step."""
    d_axis = np.linspace(-1.7, 1.7, 35)
    t_axis = np.linspace(-0.4, 0.4, 9)
    lateral = np.repeat(np.abs(d_axis)[:, None], t_axis.size, axis=1)
    return GridInvariantSet(
        d_axis,
        t_axis,
        lateral,
        D_LIM,
        SHIPPED.v_e_axis,
        SHIPPED.v_f_axis,
        SHIPPED.required_gap_table,
        0.0,
        W,
        {"note": "hand-built for the audit test"},
    )


R = _hand_set()


def _state(v_e: float, v_f: float, theta: float, d_l: float, d_f: float) -> np.ndarray:
    x = np.zeros(STATE_DIM)
    x[[P_E, V_E, V_F, THETA, D_L, D_F]] = 100.0, v_e, v_f, theta, d_l, d_f
    x[P_F] = 100.0 + d_f
    return x


def _edge_gap(v_e: float, v_f: float, above: float) -> float:
    return float(W + R.required_gap(np.array([v_e]), np.array([v_f]))[0] + above)


def _pairs() -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str]]:
    """``x1, x2 (6, 7)``, lead accelerations ``(6,)`` and each pair's kind."""
    gap_a = _state(20.0, 10.0, 0.0, 0.8, 150.0)
    gap_b = _state(20.0, 10.0, 0.0, 0.0, _edge_gap(20.0, 10.0, 0.3))
    prem_a = _state(15.0, 10.0, 0.0, 0.2, _edge_gap(15.0, 10.0, 0.01))
    prem_b = _state(15.0, 10.0, 0.0, -0.2, _edge_gap(15.0, 10.0, 0.01))
    lat_a = _state(10.0, 10.0, 0.06, 1.0, 60.0)
    lat_b = _state(10.0, 10.0, -0.06, -1.0, 60.0)
    x1 = np.stack([gap_a, gap_b, prem_a, prem_b, lat_a, lat_b])
    x2 = np.stack([gap_b, gap_a, prem_b, prem_a, lat_b, lat_a])
    acc = np.array([-8.0, -8.0, -30.0, -30.0, -8.0, -8.0])
    kinds = ["gap", "gap", "premise", "premise", "lateral", "lateral"]
    return x1, x2, acc, kinds


# what each choice does on each kind: "ok" (premise holds, both stay), "gap"/"lat" (premise
# holds, a state leaves through R_long / R_lat), "premise" (the picked state itself leaves),
# "flag" (robust: no command keeps the set, the safe action)
OUTCOME = {
    "gap": {"paper": "gap", "value": "ok", "channelwise": "ok", "robust": "ok"},
    "premise": {"paper": "premise", "value": "premise", "channelwise": "premise", "robust": "gap"},
    "lateral": {"paper": "lat", "value": "lat", "channelwise": "lat", "robust": "flag"},
}


@pytest.fixture(scope="module")
def rows() -> dict[str, AuditRow]:
    x1, x2, acc, _ = _pairs()
    assert np.all(R.contains(x1)) and np.all(R.contains(x2))  # every pair starts in R
    out = audit_pairs(
        R, x1, x2, np.zeros(6, dtype=np.int64), acc, np.full(6, I_MAX), "hand", ("C1",), ("T3",)
    )
    assert [r.choice for r in out] == list(AUDIT_CHOICES)
    return {r.choice: r for r in out}


@pytest.mark.parametrize("choice", AUDIT_CHOICES)
def test_every_field_of_every_row_on_known_pairs(rows: dict[str, AuditRow], choice: str) -> None:
    """Exact counts from the outcome table above, for every field of the row.

    Kills: the robust row filled with constants (premise all ones, no violation), ``flagged``
    not counted, the picks of ``paper``/``value`` inverted (``>=`` to ``<``), the mix of
    ``channelwise`` taking the wrong state's columns, the exits attributed to the wrong channel
    (``lat``/``gap`` swapped) and ``premise_failed`` not ``n - premise``.
    """
    _, _, _, kinds = _pairs()
    got = [OUTCOME[k][choice] for k in kinds]
    premise = sum(g not in ("premise", "flag") for g in got)
    violations = sum(g in ("gap", "lat") for g in got)
    r = rows[choice]
    assert (r.pairs, r.controller, r.choice, r.n) == ("hand", "C1", choice, 6)
    assert r.premise == premise
    assert r.violations == violations
    assert r.lateral_exits == got.count("lat")
    assert r.gap_exits == got.count("gap")
    assert r.premise_failed == 6 - premise
    assert r.flagged == got.count("flag")
    assert r.rate == pytest.approx(violations / premise)
    assert (r.ci_low, r.ci_high) == pytest.approx(clopper_pearson(violations, premise))


def test_the_table_shows_every_row(rows: dict[str, AuditRow]) -> None:
    text = audit_table(list(rows.values()))
    lines = text.strip().splitlines()
    assert len(lines) == 2 + len(AUDIT_CHOICES)
    robust = next(line for line in lines if "| robust |" in line)
    cells = [c.strip() for c in robust.strip("|").split("|")]
    r = rows["robust"]
    assert cells[3:5] == [str(r.premise), str(r.violations)]
    assert cells[-2:] == [str(r.premise_failed), str(r.flagged)]


def test_the_pairs_do_what_the_table_says() -> None:
    """The outcome table's premises, stepped directly: each state with its own action and with
    the other's (kills audit mutants that step the wrong state or use the wrong action)."""
    x1, x2, acc, kinds = _pairs()
    stepper = WorldStepper()
    integral = np.full(6, I_MAX)
    u1 = _controls(x1, "C1", "T3", integral, stepper)
    u2 = _controls(x2, "C1", "T3", integral, stepper)

    def stays(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return R.contains(step_with(x, u, "C1", "T3", acc, integral, stepper, 30.0))

    own1, own2 = stays(x1, u1), stays(x2, u2)
    cross1, cross2 = stays(x1, u2), stays(x2, u1)  # each state under the other's action
    k = np.array(kinds)
    lateral, premise = k == "lateral", k == "premise"
    np.testing.assert_array_equal(own1, ~premise)  # only the 30 m/s^2 lead defeats one's own
    np.testing.assert_array_equal(own2, ~premise)
    np.testing.assert_array_equal(cross1[lateral], [False, False])
    np.testing.assert_array_equal(cross2[lateral], [False, False])
    # the gap pairs: the off-centre state's cruise lets the gap state leave, not the reverse
    gap_state_second = np.array([True, False])  # gap_b is x2 in pair 0, x1 in pair 1
    gap = k == "gap"
    np.testing.assert_array_equal(cross2[gap], ~gap_state_second)
    np.testing.assert_array_equal(cross1[gap], gap_state_second)
