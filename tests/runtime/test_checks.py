"""The runtime without hidden ACC assumptions: layouts and constants are explicit, and what does
not fit is refused when the corrector, risk or invariant set is built, with a message that says
what to pass (each case was a raw numpy error, or a silent fallback, before)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from percorr.contracts import BoundedErrorContract
from percorr.errors import ConfigError
from percorr.rng import make_rng
from percorr.runtime import (
    ACC,
    BoxInvariantSet,
    ChassisTracker,
    ConsistencyMonitor,
    CorrectionPipeline,
    GridInvariantSet,
    MonitorConfig,
    RiskFunction,
    RuntimeCorrector,
    SystemSpec,
    ValueCorrector,
    check_invariant_set,
    load_invariant_set,
    save_invariant_set,
)
from percorr.runtime.corrector import check_observe
from percorr.types import (
    NO_LEAD_DISTANCE,
    STATE_NAMES,
    observation_from_state,
)

INF = math.inf
HIGHWAY = SystemSpec("highway", lane_width=4.0, vehicle_length=5.0, sensor_range=80.0)


def _exact(names=("theta", "d_L", "d_F"), cols=(0, 1, 2), err=0.1) -> BoundedErrorContract:
    d = len(names)
    return BoundedErrorContract(names, cols, [-err] * d, [err] * d, 16, make_rng(0))


def _box7() -> BoxInvariantSet:
    return BoxInvariantSet([-INF] * 4 + [-0.5, -1.5, 8.0], [INF] * 4 + [0.5, 1.5, INF])


# ---------------------------------------------------------------------------- the ACC defaults
def test_acc_defaults_are_the_acc_preset_unchanged() -> None:
    corr = RuntimeCorrector(_exact(), _box7())
    assert corr.system is ACC and corr.state_names == STATE_NAMES
    assert corr.observe is observation_from_state
    assert corr.risk == RiskFunction.paper()
    assert (
        RiskFunction.paper() == RiskFunction.paper(system="acc") == RiskFunction.paper(system=ACC)
    )
    j = RiskFunction.paper()
    assert j.weights == (0.0, 0.0, 0.0, 0.0, 0.2, 0.4, 0.4)
    assert j.safe_lower[4:] == (-math.pi / 2, -1.75, 4.79)
    assert j.safe_upper[4:] == (math.pi / 2, 1.75, INF)
    x = np.array([[0.0, 0.0, 20.0, 18.0, 0.03, -0.4, 150.0], [0, 0, 1, 1, 0.0, 0.2, 30.0]])
    np.testing.assert_array_equal(ACC.observe(x), observation_from_state(x))


def test_a_system_spec_sets_the_constants_of_the_paper_risk() -> None:
    j = RiskFunction.paper(system=HIGHWAY)
    assert j.safe_lower[4:] == (-math.pi / 2, -2.0, 5.0) and j.safe_upper[5] == 2.0
    # 0.4 / (L/2 - |d_L|) on a 4 m lane
    x = np.zeros(7)
    x[6] = 500.0
    x[5] = 1.5
    assert j(x) == pytest.approx(0.4 / 0.5)
    # the system's h*: the gap beyond its 80 m sensor reads "no lead"
    y = HIGHWAY.observe(np.array([[0, 0, 0, 0, 0.1, 0.2, 90.0], [0, 0, 0, 0, 0.1, 0.2, 50.0]]))
    np.testing.assert_array_equal(y[:, 2], [NO_LEAD_DISTANCE, 50.0])
    corr = RuntimeCorrector(_exact(), _box7(), system=HIGHWAY)
    assert corr.risk == j and corr.system is HIGHWAY
    with pytest.raises(ConfigError, match="unknown system 'highway'"):
        RiskFunction.paper(system="highway")
    assert SystemSpec.from_dict(HIGHWAY.to_dict()) == HIGHWAY


def test_a_system_spec_checks_its_own_fields() -> None:
    with pytest.raises(ConfigError, match="gap='gap' is not a state column"):
        SystemSpec(
            "mine",
            state_names=("d", "psi"),
            observation=("d",),
            heading="psi",
            lateral="d",
            gap="gap",
        )
    with pytest.raises(ConfigError, match="observation must name state columns"):
        SystemSpec("mine", observation=("speed",))
    with pytest.raises(ConfigError, match="lane_width"):
        SystemSpec("mine", lane_width=-1.0)
    with pytest.raises(ConfigError, match="twice the sensor range"):
        SystemSpec("mine", sensor_range=600.0)


def test_paper_risk_over_another_layout_by_name() -> None:
    spec = SystemSpec(
        "three",
        state_names=("heading", "offset", "gap"),
        observation=("heading", "offset", "gap"),
        heading="heading",
        lateral="offset",
        gap="gap",
        lane_width=3.0,
        vehicle_length=4.0,
    )
    j = RiskFunction.paper(system=spec)
    assert j.weights == (0.2, 0.4, 0.4) and j.safe_lower == (-math.pi / 2, -1.5, 4.0)


# ------------------------------------------------------------------- raw errors, now checked
def test_three_column_state_without_observe_says_what_to_pass() -> None:
    """Was: IndexError: index 4 is out of bounds for axis 1 with size 3 (at the first step)."""
    three = ("theta", "d_L", "d_F")
    risk = RiskFunction((0.2, 0.4, 0.4), (-1.5, -1.75, 4.79), (1.5, 1.75, INF))
    box = BoxInvariantSet([-0.5, -1.5, 8.0], [0.5, 1.5, INF])
    with pytest.raises(ConfigError, match=r"not percorr's ACC layout.*pass observe="):
        RuntimeCorrector(_exact(), box, risk, state_names=three)
    with pytest.raises(ConfigError, match="pass risk= and observe="):
        RuntimeCorrector(_exact(), box, state_names=three)
    # the ACC h* handed over explicitly on a 3-column state: refused when built
    with pytest.raises(ConfigError, match=r"observe= \(h\*\) fails on \(B, 3\) states"):
        RuntimeCorrector(_exact(), box, risk, state_names=three, observe=observation_from_state)
    ok = RuntimeCorrector(_exact(), box, risk, state_names=three, observe=lambda x: x)
    out = ok.correct(np.array([[0.0, 0.2, 40.0]]))
    assert out.y_hat is not None and out.y_hat.shape == (1, 3)


def test_box_set_over_the_wrong_columns_is_refused_when_built() -> None:
    """Was: ValueError: operands could not be broadcast together with shapes (1,7) (3,)."""
    box3 = BoxInvariantSet([-0.5, -1.5, 8.0], [0.5, 1.5, INF])
    with pytest.raises(ConfigError, match="the box R has 3 columns, the state has 7"):
        RuntimeCorrector(_exact(), box3)
    with pytest.raises(ConfigError, match="bounds 3 state columns"):
        box3.contains(np.zeros((1, 7)))
    named = BoxInvariantSet([0.0, 0.0], [1.0, 1.0], state_names=("a", "b"))
    with pytest.raises(ConfigError, match="reads the state columns"):
        check_invariant_set(named, ("b", "a"))
    with pytest.raises(ConfigError, match="2 state names for a box of 3"):
        BoxInvariantSet([0, 0, 0], [1, 1, 1], state_names=("a", "b"))

    class Broken:
        def contains(self, x):
            return x[:, 9] > 0

    with pytest.raises(ConfigError, match="fails on \\(N, 7\\) states"):
        check_invariant_set(Broken(), STATE_NAMES)

    class NotBool:
        def contains(self, x):
            return x.sum(axis=1)

    with pytest.raises(ConfigError, match="must return \\(N,\\) bool"):
        check_invariant_set(NotBool(), STATE_NAMES)
    with pytest.raises(ConfigError, match="no contains"):
        check_invariant_set(object(), STATE_NAMES)


def test_risk_over_the_wrong_columns_is_refused_when_built() -> None:
    risk3 = RiskFunction((0.2, 0.4, 0.4), (-1.5, -1.75, 4.79), (1.5, 1.75, INF))
    with pytest.raises(ConfigError, match="reads 3 columns, the state has 7"):
        RuntimeCorrector(_exact(), _box7(), risk3)

    class NoHull:
        dim = 7

        def __call__(self, x):
            return np.asarray(x)[..., 5] ** 2

    with pytest.raises(ConfigError, match="candidates='samples'"):
        RuntimeCorrector(_exact(), _box7(), NoHull())  # type: ignore[arg-type]
    RuntimeCorrector(_exact(), _box7(), NoHull(), candidates="samples")  # type: ignore[arg-type]


def test_context_with_nan_is_an_error_not_a_silent_fallback() -> None:
    """Was: every row fell back (n_inside 0) without a word."""
    corr = RuntimeCorrector(_exact(), _box7())
    y = np.array([[0.0, 0.2, 40.0], [0.0, 0.1, 30.0]])
    ctx = np.zeros((2, 7))
    ctx[:, :2] = np.nan  # stations unknown
    with pytest.raises(ConfigError, match=r"NaN or infinity in the column\(s\) \['p_E', 'p_F'\]"):
        corr.correct(y, ctx)
    with pytest.raises(ConfigError, match=r"context must have shape \(2, 7\)"):
        corr.correct(y, np.zeros((2, 3)))
    with pytest.raises(ConfigError, match="pass context="):
        corr.correct(y)
    # NaN in a column the contract predicts is overwritten, so it is no error
    ctx = np.zeros((2, 7))
    ctx[:, 4:] = np.nan
    out = corr.correct(y, ctx)
    assert not out.fallback.any()


def test_check_observe_reports_the_width() -> None:
    assert check_observe(observation_from_state, STATE_NAMES) == 3
    with pytest.raises(ConfigError, match="must map"):
        check_observe(lambda x: x[:, 0], STATE_NAMES)


# ---------------------------------------------------------------------------- grid R and its layout
def _grid(**kw) -> GridInvariantSet:
    ax = np.linspace(-1.0, 1.0, 5)
    v = np.linspace(0.0, 30.0, 4)
    return GridInvariantSet(
        ax, ax * 0.1, np.abs(ax)[:, None] + np.zeros((5, 5)), 1.0, v, v, np.full((4, 4), 10.0),
        0.0, kw.pop("vehicle_length", 5.0), {}, **kw
    )  # fmt: skip


def test_grid_set_takes_a_layout_and_a_lane_width(tmp_path) -> None:
    names = ("v_E", "v_F", "theta", "d_L", "d_F")
    rset = _grid(state_names=names, lane_width=4.0)
    x = np.array([[20.0, 20.0, 0.0, 0.5, 30.0], [20.0, 20.0, 0.0, 0.5, 12.0]])
    np.testing.assert_array_equal(rset.contains(x), [True, False])
    with pytest.raises(ConfigError, match="reads states of 5 columns"):
        rset.contains(np.zeros((1, 7)))
    lo, _ = rset.bounding_box()
    assert lo.shape == (5,) and lo[4] == 15.0
    p = save_invariant_set(rset, tmp_path / "r.npz")
    back = load_invariant_set(p)
    assert back.state_names == names and back.lane_width == 4.0
    np.testing.assert_array_equal(back.contains(x), rset.contains(x))
    # an ACC set's file holds exactly the keys it always held
    assert "state_names" not in _grid().to_arrays() and "lane_width" not in _grid().to_arrays()
    with pytest.raises(ConfigError, match="lacks \\['v_F'\\]"):
        _grid(state_names=("v_E", "theta", "d_L", "d_F"))
    # the lateral level is checked against the system's own lane
    with pytest.raises(ConfigError, match=r"lane departure on a 1\.5 m lane"):
        _grid(lane_width=1.5)


def test_correctors_check_the_grid_sets_layout() -> None:
    names = ("v_E", "v_F", "theta", "d_L", "d_F")
    rset = _grid(state_names=names)
    with pytest.raises(ConfigError, match="reads the state columns"):
        RuntimeCorrector(_exact(), rset)
    with pytest.raises(ConfigError, match="ValueCorrector reads the ACC layout"):
        ValueCorrector(_exact(), rset)
    acc = _grid()
    v = ValueCorrector(_exact(), acc)
    ctx = np.zeros((1, 7))
    ctx[0, 2] = np.nan
    with pytest.raises(ConfigError, match=r"\['v_E'\]"):
        v.correct(np.array([[0.0, 0.2, 40.0]]), ctx)


def test_pipeline_checks_the_monitor_columns_when_built() -> None:
    from percorr.sim.vehicle import Chassis

    gap_only = _exact(("d_F",), (2,))
    corr = RuntimeCorrector(gap_only, _box7())
    mon = ConsistencyMonitor(MonitorConfig(), ChassisTracker(Chassis()))
    with pytest.raises(ConfigError, match="this contract covers \\['d_F'\\]"):
        CorrectionPipeline(corr, monitor=mon)
    with pytest.raises(ConfigError, match=r"needs \.contract"):
        CorrectionPipeline(object())  # type: ignore[arg-type]
    CorrectionPipeline(corr)  # without a monitor any columns will do
