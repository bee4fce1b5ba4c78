"""Exact values of the run-time monitor and the robust corrector where their behaviour tests
leave them open: a scene leaving the batch takes nothing of the others with it, each channel of
the monitor's filter on a hand-set past, its vote, hold and propagation, the monitored contract
as the inner one's set passed through the monitor, the fallback observation's shift; the robust
corrector's settings, its own reading of R_lat on and off the grid, and the lattice state it
reports.
"""

from __future__ import annotations

import numpy as np
import pytest

from percorr.contracts import BoundedErrorContract, SampleSet
from percorr.errors import ConfigError
from percorr.rng import make_rng
from percorr.runtime.invariant import load_invariant_set
from percorr.runtime.monitor import (
    ConsistencyMonitor,
    FallbackPolicy,
    MonitorConfig,
    MonitoredContract,
)
from percorr.runtime.motion import ChassisTracker, MotionBounds, propagate_box
from percorr.runtime.robust import (
    RobustConfig,
    RobustCorrector,
    _encode_range,
    _lateral_value,
    lateral_table,
)
from percorr.sim.vehicle import Chassis
from percorr.types import NO_LEAD_DISTANCE, SENSOR_RANGE

NAMES = ("theta", "d_L", "d_F")
STATE = (
    "_lo",
    "_hi",
    "_have",
    "_agree_steps",
    "_used_lo",
    "_used_hi",
    "_new_lo",
    "_new_hi",
    "_raw_lo",
    "_raw_hi",
    "fired_lateral",
    "fired_gap",
    "fallback",
    "outside",
    "_inside_steps",
)
HISTORY = ("_hist_lo", "_hist_hi", "_hist_ok")


def _sets(steps: int) -> tuple[np.ndarray, np.ndarray]:
    """``(steps, 4, 3)`` box corners of four scenes: steady, a lateral jump at step 3, a gap
    jump at step 4, steady with a wider box; the rows differ so that a row mix-up shows."""
    centre = np.array([[0.0, 0.1, 40.0], [0.02, -0.3, 35.0], [-0.01, 0.4, 30.0], [0.0, 0.0, 50.0]])
    half = np.array([[0.05, 0.3, 3.0], [0.04, 0.2, 2.0], [0.05, 0.3, 3.0], [0.1, 0.5, 5.0]])
    c = np.repeat(centre[None], steps, axis=0)
    c[3:, 1, 1] += 2.0  # disjoint from the propagated set: fires
    c[4:, 2, 2] -= 15.0
    return c - half, c + half


def _drive(monitor: ConsistencyMonitor, rows: np.ndarray, steps: int, start: int = 0) -> None:
    lo, hi = _sets(steps)
    v = np.array([10.0, 12.0, 8.0, 15.0])[rows]
    u = np.zeros((rows.size, 3))
    u[:, 0] = np.array([0.2, 0.0, 0.1, 0.3])[rows]
    u[:, 2] = np.array([0.05, -0.05, 0.0, 0.1])[rows]
    for t in range(start, steps):
        monitor.begin_step(v)
        samples = np.repeat(0.5 * (lo[t, rows] + hi[t, rows])[:, None], 2, axis=1)
        monitor.filter(SampleSet(samples, lo[t, rows], hi[t, rows], NAMES, np.ones(3), 0.0, True))
        monitor.end_step(u)


@pytest.mark.parametrize("tighten", ["vote", "all"])
def test_select_keeps_each_remaining_scene_exactly(tighten: str) -> None:
    """After scenes leave the batch, every array of the monitor (and its tracker) is what a
    monitor that ran only the remaining scenes holds, and the next steps agree bit for bit.

    Kills: any name dropped from or misspelt in ``select``'s lists, ``a.shape[0] == b`` or
    ``a.shape[1] == b`` negated, the history indexed on the wrong axis, ``self.tracker.select``
    dropped."""
    config = MonitorConfig(tighten=tighten, tighten_gap="vote" if tighten == "vote" else "all")
    full = ConsistencyMonitor(config, ChassisTracker(Chassis()))
    keep = np.array([3, 1, 2])
    alone = ConsistencyMonitor(config, ChassisTracker(Chassis()))
    _drive(full, np.arange(4), 6)
    _drive(alone, keep, 6)
    assert full.fired.any() or full.fallback.any()  # the jumps were seen
    full.select(keep)
    assert all(hasattr(full, name) for name in STATE)
    for name in (*STATE, *(HISTORY if tighten == "vote" else ())):
        np.testing.assert_array_equal(getattr(full, name), getattr(alone, name), err_msg=name)
    np.testing.assert_array_equal(full.tracker.state, alone.tracker.state)
    assert full._hist_lo.shape[0] == (4 if tighten == "vote" else 0)
    # ... and the monitors go on alike
    _drive(full, keep, 9, start=6)
    _drive(alone, keep, 9, start=6)
    for name in (*STATE, *HISTORY):
        np.testing.assert_array_equal(getattr(full, name), getattr(alone, name), err_msg=name)


def test_monitored_contract_passes_the_inner_set_through_the_monitor() -> None:
    """Kills: ``x_names``/``y_names`` not taken from the inner contract (``()`` when it has no
    ``y_names``, its own when it has), ``calibrated`` not passed on, ``last_raw`` not the inner
    set, the output not the monitor's filter of it."""
    inner = BoundedErrorContract(
        NAMES, (0, 1, 2), (-0.03, -0.3, -1.5), (0.03, 0.3, 1.5), 6, make_rng(0)
    )
    monitor = ConsistencyMonitor(MonitorConfig(tighten="all"), ChassisTracker(Chassis()))
    mc = MonitoredContract(inner, monitor)
    assert mc.x_names == NAMES and mc.y_names == tuple(getattr(inner, "y_names", ()))
    y = np.array([[0.01, 0.2, 30.0], [-0.02, -0.4, 45.0]])
    monitor.begin_step(np.array([10.0, 12.0]))
    out = mc.predict_set(y, calibrated=False)
    raw = inner.predict_set(y, calibrated=False)
    assert mc.last_raw is not None
    np.testing.assert_array_equal(mc.last_raw.lower, raw.lower)
    np.testing.assert_array_equal(out.lower, monitor._used_lo)
    np.testing.assert_array_equal(out.upper, monitor._used_hi)
    np.testing.assert_array_equal(monitor._new_lo, raw.lower)

    class Bare:
        x_names = NAMES

        def predict_set(self, Y: np.ndarray, *, calibrated: bool = True) -> SampleSet:
            seen.append(calibrated)
            return raw

    class Named(Bare):
        y_names = ("theta_hat", "d_L_hat", "d_F_hat")

    seen: list[bool] = []
    bare = MonitoredContract(Bare(), ConsistencyMonitor(MonitorConfig(), ChassisTracker(Chassis())))
    assert bare.y_names == () and bare.x_names == NAMES
    named = MonitoredContract(Named(), bare.monitor)
    assert named.y_names == ("theta_hat", "d_L_hat", "d_F_hat")
    bare.predict_set(y)
    bare.predict_set(y, calibrated=False)
    assert seen == [True, False]


def test_fallback_observation_moves_the_seen_lead_by_the_gap_time_and_copies() -> None:
    """Kills: the input modified in place (``copy=True`` to ``False``/``None``), the speed
    floor ``max(v_E, 0)`` changed (``1.0``), the shift applied to unseen leads or to rows
    not in fallback."""
    policy = FallbackPolicy(MonitorConfig(gap_time=1.5))
    y = np.array(
        [[0.0, 0.1, 30.0], [0.0, 0.1, 30.0], [0.0, 0.1, NO_LEAD_DISTANCE], [0.0, 0.1, 20.0]]
    )
    before = y.copy()
    v_e = np.array([0.5, -2.0, 10.0, 10.0])
    out = policy.observation(y, v_e, np.array([True, True, True, False]))
    np.testing.assert_array_equal(y, before)
    np.testing.assert_array_equal(out[:, 2], [30.0 - 0.75, 30.0, NO_LEAD_DISTANCE, 20.0])
    np.testing.assert_array_equal(out[:, :2], y[:, :2])
    assert policy.observation(y, v_e, np.zeros(4, dtype=bool)) is y


def test_vote_takes_the_m_plus_first_tightest_face_of_the_valid_sets() -> None:
    """``_vote`` on a hand-set history (window 4, one miss allowed; two columns): each face is
    the second tightest of the valid sets' faces; a row with too few valid sets, or whose
    consensus is empty, keeps the new set; a consensus of one point is used.

    Kills: the invalid past sets filled with ``+inf`` instead of ``-inf`` (row 1), the sign of
    the lower faces' sort, the sorts or the counts over the wrong axis (``axis=None``, the last
    axis), ``v_lo <= v_hi`` made strict (row 3), the emptiness test over the whole batch (row 4
    against the others), the consensus not used (``np.where(None, ...)``)."""
    mon = ConsistencyMonitor(
        MonitorConfig(tighten="vote", vote_window=4, vote_misses=1), ChassisTracker(Chassis())
    )
    mon.reset(5)
    lo = np.array([[0.0, 1.0, 0], [0.0, 1.0, 0], [0.0, 1.0, 0], [0.5, 1.0, 0], [0.0, 1.0, 0]])
    hi = np.array([[1.0, 3.0, 9], [1.0, 3.0, 9], [1.0, 3.0, 9], [0.5, 3.0, 9], [1.0, 3.0, 9]])
    h_lo = np.zeros((3, 5, 3))
    h_hi = np.full((3, 5, 3), 9.0)
    ok = np.ones((3, 5), dtype=bool)
    # row 0: every set valid
    h_lo[:, 0, :2] = [[0.3, 0.5], [-0.2, 0.9], [0.1, 2.0]]
    h_hi[:, 0, :2] = [[0.8, 2.5], [1.5, 3.5], [0.9, 2.8]]
    # row 1: one valid past set, the others garbage
    h_lo[:, 1, :2] = [[-0.5, 1.2], [5.0, 5.0], [5.0, 5.0]]
    h_hi[:, 1, :2] = [[0.7, 2.0], [-5.0, -5.0], [-5.0, -5.0]]
    ok[1:, 1] = False
    # row 2: no valid past set (the new one alone is too few)
    h_lo[:, 2, :2] = 0.4
    h_hi[:, 2, :2] = 0.6
    ok[:, 2] = False
    # row 3: the consensus of column 0 is the point 0.5
    h_lo[:, 3, :2] = [[0.5, 1.5], [0.2, 1.6], [0.1, 0.9]]
    h_hi[:, 3, :2] = [[0.6, 2.5], [0.5, 2.6], [0.9, 3.5]]
    # row 4: column 1's consensus is empty (two sets above 2.0, two below 1.5)
    h_lo[:, 4, :2] = [[0.0, 2.0], [0.0, 2.2], [0.0, 0.0]]
    h_hi[:, 4, :2] = [[1.0, 3.0], [1.0, 3.0], [1.0, 1.5]]
    hi[4, 1] = 1.4
    mon._hist_lo, mon._hist_hi, mon._hist_ok = h_lo, h_hi, ok
    v_lo, v_hi = mon._vote(lo, hi, slice(0, 2))
    np.testing.assert_array_equal(
        v_lo, [[0.1, 1.0], [-0.5, 1.0], [0.0, 1.0], [0.5, 1.5], [0.0, 1.0]]
    )
    np.testing.assert_array_equal(
        v_hi, [[0.9, 2.8], [1.0, 3.0], [1.0, 3.0], [0.5, 2.6], [1.0, 1.4]]
    )


# ---------------------------------------------------------------------------------------------
# one filter step on a hand-set past: four scenes
# ---------------------------------------------------------------------------------------------
# new sets: all four the same box
NEW_LO = np.tile([0.0, 0.0, 10.0], (4, 1))
NEW_HI = np.tile([1.0, 1.0, 20.0], (4, 1))
# the propagated used sets: 0 overlaps, 1 is disjoint in d_L (fires laterally), 2 touches the new
# box at its upper corner, 3 has no past (a new scene)
PAST_LO = np.array([[0.5, -1.0, 15.0], [0.0, 2.0, 12.0], [1.0, 1.0, 20.0], [9.0, 9.0, 99.0]])
PAST_HI = np.array([[2.0, 0.5, 30.0], [1.0, 3.0, 25.0], [2.0, 2.0, 30.0], [9.5, 9.5, 99.5]])
# the propagated raw (new) sets, which mode "last" intersects with
RAW_LO = np.array([[0.2, 0.2, 12.0], [0.0, 2.0, 12.0], [1.0, 1.0, 20.0], [9.0, 9.0, 99.0]])
RAW_HI = np.array([[0.8, 2.0, 18.0], [1.0, 3.0, 25.0], [2.0, 2.0, 30.0], [9.5, 9.5, 99.5]])


def _filtered(tighten: str, tighten_gap: str, hold: float = 1.0):
    mon = ConsistencyMonitor(
        MonitorConfig(tighten=tighten, tighten_gap=tighten_gap, hold=hold),
        ChassisTracker(Chassis()),
    )
    mon.reset(4)
    mon.begin_step(np.full(4, 10.0))
    mon._have = np.array([True, True, True, False])
    mon._lo, mon._hi, mon._raw_lo, mon._raw_hi = PAST_LO, PAST_HI, RAW_LO, RAW_HI
    samples = np.stack([NEW_LO - 5.0, NEW_HI + 5.0, 0.5 * (NEW_LO + NEW_HI)], axis=1)
    pset = SampleSet(samples, NEW_LO, NEW_HI, NAMES, np.ones(3), 0.25, True)
    return mon, mon.filter(pset)


@pytest.mark.parametrize(
    ("tighten", "tighten_gap", "lo", "hi"),
    [
        (
            "off",
            "all",
            [[0.0, 0.0, 15.0], [0.0, 2.0, 12.0], [0.0, 0.0, 20.0], [0.0, 0.0, 10.0]],
            [[1.0, 1.0, 20.0], [1.0, 3.0, 20.0], [1.0, 1.0, 20.0], [1.0, 1.0, 20.0]],
        ),
        (
            "last",
            "off",
            [[0.2, 0.2, 10.0], [0.0, 2.0, 10.0], [1.0, 1.0, 10.0], [0.0, 0.0, 10.0]],
            [[0.8, 1.0, 20.0], [1.0, 3.0, 20.0], [1.0, 1.0, 20.0], [1.0, 1.0, 20.0]],
        ),
        (
            "all",
            "last",
            [[0.5, 0.0, 12.0], [0.0, 2.0, 12.0], [1.0, 1.0, 20.0], [0.0, 0.0, 10.0]],
            [[1.0, 0.5, 18.0], [1.0, 3.0, 20.0], [1.0, 1.0, 20.0], [1.0, 1.0, 20.0]],
        ),
    ],
)
def test_filter_intersects_each_channel_as_configured(tighten, tighten_gap, lo, hi) -> None:
    """The set used on a hand-set past, per channel (``theta, d_L`` by ``tighten``, ``d_F`` by
    ``tighten_gap``): ``off`` the new set, ``all`` its intersection with the propagated used
    set, ``last`` with the propagated new set; a channel whose sets are disjoint fires and
    coasts on the propagated set; sets that only touch agree, and their intersection (a point)
    is used; a scene without a past keeps the new set. The samples are clipped into the box,
    the quantile and calibration flag carried over.

    Kills: the channels' column slices changed, the modes' names mistyped or their branches
    swapped (``mode == "all"`` negated or forced), ``<=`` made strict in the agreement or the
    intersection test, the agreement or emptiness test over the whole batch (``axis=None``),
    the intersection not used (``np.where(None, ...)``), either side of the samples' clip
    dropped, the quantile or flag not passed on."""
    mon, out = _filtered(tighten, tighten_gap)
    np.testing.assert_array_equal(out.lower, lo)
    np.testing.assert_array_equal(out.upper, hi)
    np.testing.assert_array_equal(mon.fired_lateral, [False, True, False, False])
    np.testing.assert_array_equal(mon.fired_gap, [False, False, False, False])
    np.testing.assert_array_equal(mon.fallback, [False, True, False, False])
    np.testing.assert_array_equal(out.samples[:, 0], out.lower)
    np.testing.assert_array_equal(out.samples[:, 1], out.upper)
    np.testing.assert_array_equal(out.samples[:, 2], np.clip(0.5 * (NEW_LO + NEW_HI), lo, hi))
    assert (out.quantile, out.calibrated, out.names) == (0.25, True, NAMES)
    np.testing.assert_array_equal(mon._new_lo, NEW_LO)


def test_filter_votes_when_asked() -> None:
    """Mode ``vote`` uses the consensus of :meth:`_vote` (kills the mode's name mistyped)."""
    mon = ConsistencyMonitor(
        MonitorConfig(tighten="vote", tighten_gap="off", vote_window=3), ChassisTracker(Chassis())
    )
    mon.reset(4)
    mon.begin_step(np.full(4, 10.0))
    mon._have = np.array([True, True, True, False])
    mon._lo, mon._hi, mon._raw_lo, mon._raw_hi = PAST_LO, PAST_HI, RAW_LO, RAW_HI
    mon._hist_lo = np.stack([RAW_LO, RAW_LO - 0.1])
    mon._hist_hi = np.stack([RAW_HI, RAW_HI + 0.1])
    mon._hist_ok = np.ones((2, 4), dtype=bool)
    v_lo, v_hi = mon._vote(NEW_LO, NEW_HI, slice(0, 2))
    out = mon.filter(SampleSet(np.stack([NEW_LO], 1), NEW_LO, NEW_HI, NAMES, np.ones(3)))
    keep = ~mon.fired_lateral
    np.testing.assert_array_equal(out.lower[keep, :2], v_lo[keep])
    np.testing.assert_array_equal(out.upper[keep, :2], v_hi[keep])
    assert not np.array_equal(v_lo[0], NEW_LO[0, :2])  # the consensus is not the new set


def test_fallback_holds_for_hold_seconds_and_at_least_the_firing_step() -> None:
    """With ``hold = 0`` the fallback lasts the firing step only; with ``hold = 0.1 s`` (two
    steps) it also covers the next agreeing step. Kills: the floor ``max(hold_steps, 1)``
    changed (``2``), the hold not divided by ``dt``."""
    for hold, expect in ((0.0, [False, False]), (0.1, [True, False])):
        mon, _ = _filtered("off", "off", hold=hold)
        assert mon.fallback[1]
        seen = []
        for _ in range(2):
            mon._have = np.array([True, True, True, False])
            mon._lo, mon._hi = NEW_LO, NEW_HI  # now they agree everywhere
            mon.filter(SampleSet(np.stack([NEW_LO], 1), NEW_LO, NEW_HI, NAMES, np.ones(3)))
            assert not mon.fired.any()
            seen.append(bool(mon.fallback[1]))
        assert seen == expect, hold


def test_end_step_propagates_with_the_configured_bounds() -> None:
    """The used, new and past sets are moved by :func:`propagate_box` with the monitor's own
    motion bounds, the history shifted by one (kills ``bounds`` not passed to any of the three
    calls, the history's order, a fresh past entry not marked valid)."""
    bounds = MotionBounds(kappa_max=0.02, lead_brake=3.0, lead_accel=1.0)
    mon = ConsistencyMonitor(
        MonitorConfig(bounds=bounds, tighten="vote", vote_window=3), ChassisTracker(Chassis())
    )
    mon.reset(2)
    mon.begin_step(np.array([10.0, 14.0]))
    lo, hi = NEW_LO[:2], NEW_HI[:2]
    mon.filter(SampleSet(np.stack([lo], 1), lo, hi, NAMES, np.ones(3)))
    u = np.array([[0.3, 0.0, 0.1], [0.0, 0.4, -0.2]])
    dx, dy, dpsi = mon.tracker.displacement(u)
    dt = mon.tracker.dt
    past_lo, past_hi = mon._hist_lo.copy(), mon._hist_hi.copy()
    mon.end_step(u)
    used = propagate_box(mon._used_lo, mon._used_hi, dx, dy, dpsi, dt, bounds)
    np.testing.assert_array_equal(mon._lo, used[0])
    np.testing.assert_array_equal(mon._hi, used[1])
    raw = propagate_box(lo, hi, dx, dy, dpsi, dt, bounds)
    np.testing.assert_array_equal(mon._raw_lo, raw[0])
    np.testing.assert_array_equal(mon._hist_lo[0], raw[0])
    moved = propagate_box(past_lo[0], past_hi[0], dx, dy, dpsi, dt, bounds)
    np.testing.assert_array_equal(mon._hist_lo[1], moved[0])
    np.testing.assert_array_equal(mon._hist_hi[1], moved[1])
    np.testing.assert_array_equal(mon._hist_ok, [[True, True], [False, False]])
    assert mon._hist_ok.dtype == bool
    default = propagate_box(lo, hi, dx, dy, dpsi, dt)
    assert not np.array_equal(default[0], raw[0])  # the bounds matter here


def test_reset_starts_every_scene_afresh() -> None:
    """After ``reset`` nothing has fired, no scene is in fallback, and the next
    ``begin_step`` starts the chassis at the odometry speed (kills the tracker left with one
    stale row, the flags left ``None``)."""
    mon = ConsistencyMonitor(MonitorConfig(tighten="last"), ChassisTracker(Chassis()))
    mon.reset(1)
    np.testing.assert_array_equal(mon.fired, [False])
    np.testing.assert_array_equal(mon.fallback, [False])
    mon.begin_step(np.array([12.0]))
    assert mon.tracker.state[0, 3] == 12.0
    lo, hi = NEW_LO[:1], NEW_HI[:1]
    out = mon.filter(SampleSet(np.stack([lo], 1), lo, hi, NAMES, np.ones(3)))
    np.testing.assert_array_equal(out.lower, lo)  # no past: the new set, in mode "last" too


def test_filter_refuses_a_set_over_other_columns() -> None:
    mon = ConsistencyMonitor(MonitorConfig(), ChassisTracker(Chassis()))
    bad = SampleSet(
        np.zeros((1, 1, 3)), np.zeros((1, 3)), np.ones((1, 3)), ("a", "b", "c"), np.ones(3)
    )
    with pytest.raises(ConfigError) as info:
        mon.filter(bad)
    assert str(info.value) == (
        "the monitor needs a contract over ('theta', 'd_L', 'd_F'), got ('a', 'b', 'c')"
    )


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"lattice": 1}, "RobustConfig.lattice must be >= 2, got 1"),
        (
            {"nominal": "median"},
            "RobustConfig.nominal must be one of ('observation', 'centre', 'paper', "
            "'paper_lateral'), got 'median'",
        ),
    ],
)
def test_robust_settings_are_checked_with_their_message(kwargs, message: str) -> None:
    """Kills: the messages of ``RobustConfig``'s checks replaced (``ConfigError(None)``)."""
    with pytest.raises(ConfigError) as info:
        RobustConfig(**kwargs)
    assert str(info.value) == message
    RobustConfig(lattice=2)  # the smallest lattice is accepted


def test_robust_reads_r_lat_exactly_as_r_does_on_and_off_the_grid() -> None:
    """The robust corrector's own bilinear reading of R's lateral table equals
    :meth:`GridInvariantSet.lateral` everywhere: at the nodes, on the grid's edges, within the
    1e-9-cell tolerance outside them, half a cell outside (``inf``) and inside the cells.

    Kills: mutants of ``_lateral_value``'s grid test (the tolerance's sign or size, ``n - 1``
    changed, a comparison made strict where a point lies exactly on the edge) and of its cell
    index clip (lower bound dropped or 1, upper bound dropped or moved)."""
    inv = load_invariant_set()
    table = lateral_table(inv)
    d, t = inv.d_axis, inv.theta_axis

    def probes(a: np.ndarray) -> np.ndarray:
        h = a[1] - a[0]
        edges = [a[0], a[-1], a[0] - 1e-10 * h, a[-1] + 1e-10 * h, a[0] - 0.5 * h, a[-1] + 0.5 * h]
        inner = a[0] + (a[-1] - a[0]) * np.array([0.013, 0.37, 0.5, 0.91, 0.999])
        return np.concatenate([a[[0, 1, -2, -1]], a[1:-1:7], edges, inner, a[:-1] + 0.5 * h])

    dd, tt = np.meshgrid(probes(d), probes(t), indexing="ij")
    ours = _lateral_value(table, dd.ravel(), tt.ravel())
    ref = inv.lateral(dd.ravel(), tt.ravel())
    np.testing.assert_array_equal(np.isinf(ours), np.isinf(ref))
    finite = np.isfinite(ref)
    assert 0.5 < finite.mean() < 1.0  # both kinds of point are probed
    np.testing.assert_allclose(ours[finite], ref[finite], rtol=1e-9, atol=1e-9)


def test_robust_y_hat_is_the_lattice_state_whose_steer_was_taken_even_the_last() -> None:
    """Lattice 2 near R's left edge (``d_L`` 1.6-1.65 m): of the lattice's steers -1, 0.3, 0.1,
    -0.1 the feasible one nearest the nominal -0.3 is the last, so ``y_hat`` is the last lattice
    state, ``(theta, d_L) = (0.01, 1.65)``. Kills: the lattice index clipped one short
    (``np.minimum(pick, g * g - 2)``)."""
    inv = load_invariant_set()
    v_e, v_f = np.array([20.0]), np.array([15.0])
    tracker = ChassisTracker(Chassis())
    tracker.reset(v_e)
    corr = RobustCorrector(inv, tracker, RobustConfig(lattice=2))
    lo, hi = np.array([[-0.01, 1.6, 40.0]]), np.array([[0.01, 1.65, 60.0]])
    pset = SampleSet(np.repeat(lo[:, None], 2, axis=1), lo, hi, NAMES, np.ones(3), 0.0, True)
    cands = corr.candidates(pset, 0.5 * (lo + hi), v_e, v_f)
    u = np.zeros((6, 1, 3))
    u[:, 0] = [0.2, 0.0, 0.0]
    u[:4, 0, 2] = [-1.0, 0.3, 0.1, -0.1]
    u[4, 0, 2] = -0.3
    choice = corr.decide(cands, cands.observations, u, v_e, v_f)
    assert not choice.safe_action[0]
    assert choice.controls[0, 2] == -0.1
    np.testing.assert_array_equal(choice.y_hat[0, :2], [0.01, 1.65])
    np.testing.assert_array_equal([cands.theta[0, 3], cands.d_l[0, 3]], [0.01, 1.65])


def test_robust_candidates_refuse_what_they_cannot_use() -> None:
    """A set over other columns, and the paper's nominals without the paper's observation, are
    refused with their messages (kills the messages replaced and the nominal names mistyped)."""
    inv = load_invariant_set()
    tracker = ChassisTracker(Chassis())
    tracker.reset(np.array([10.0]))
    lo, hi = np.array([[0.0, 0.0, 30.0]]), np.array([[0.01, 0.1, 40.0]])
    y, v = 0.5 * (lo + hi), np.array([10.0])
    other = SampleSet(np.stack([lo], 1), lo, hi, ("theta", "d_L", "gap"), np.ones(3))
    with pytest.raises(ConfigError) as info:
        RobustCorrector(inv, tracker).candidates(other, y, v, v)
    assert str(info.value) == "robust needs a set over theta, d_L, d_F, got ('theta', 'd_L', 'gap')"
    pset = SampleSet(np.stack([lo], 1), lo, hi, NAMES, np.ones(3))
    for nominal in ("paper", "paper_lateral"):
        corr = RobustCorrector(inv, tracker, RobustConfig(nominal=nominal))
        with pytest.raises(ConfigError) as info:
            corr.candidates(pset, y, v, v)
        assert str(info.value) == f"nominal={nominal!r} needs the paper's corrected observation"
        assert corr.candidates(pset, y, v, v, nominal=y).nominal.shape == (1, 3)


def test_a_gap_at_the_sensor_range_is_still_seen() -> None:
    """``_encode_range`` marks a lead "not seen" only beyond the sensor range, and copies
    (kills ``>`` made ``>=``)."""
    y = np.array([[0.0, 0.1, SENSOR_RANGE], [0.0, 0.1, SENSOR_RANGE + 1e-9], [0.0, 0.1, 5.0]])
    out = _encode_range(y)
    np.testing.assert_array_equal(out[:, 2], [SENSOR_RANGE, NO_LEAD_DISTANCE, 5.0])
    assert y[1, 2] == SENSOR_RANGE + 1e-9


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (
            {"tighten": "some"},
            "MonitorConfig.tighten(_gap) must be one of ('off', 'last', 'all', 'vote')",
        ),
        (
            {"tighten_gap": "some"},
            "MonitorConfig.tighten(_gap) must be one of ('off', 'last', 'all', 'vote')",
        ),
        ({"vote_misses": 5}, "MonitorConfig needs 0 <= vote_misses < vote_window"),
        ({"vote_misses": -1}, "MonitorConfig needs 0 <= vote_misses < vote_window"),
        ({"hold": -0.1}, "MonitorConfig.hold must be >= 0"),
        ({"gap_time": float("nan")}, "MonitorConfig.gap_time must be >= 0"),
    ],
)
def test_monitor_settings_are_checked_with_their_message(kwargs, message: str) -> None:
    """Kills: the messages replaced or re-cased, ``0 <= vote_misses`` made strict (no miss
    allowed is a valid vote: the intersection of all the sets)."""
    with pytest.raises(ConfigError) as info:
        MonitorConfig(**kwargs)
    assert str(info.value) == message
    assert MonitorConfig(vote_misses=0, vote_window=1, hold=0.0).vote_misses == 0


def test_robust_nominal_observation_of_each_mode() -> None:
    """The nominal observation of each ``RobustConfig.nominal`` on two boxes (the second with
    no lead in its range, its upper ``d_F`` at the "not seen" code) and an empty box (``d_F``
    upper below lower: the whole box collapses onto its lower corner).

    Kills: the modes' names mistyped, the paper's observation not copied as given, the centre
    not the box's midpoint (``0.5 / (lo + hi)``), the unseen lead's centre not h's reading, the
    paper's lateral columns not taken in ``paper_lateral``, the empty box not collapsed
    (``np.where(None, lo, hi)``)."""
    inv = load_invariant_set()
    tracker = ChassisTracker(Chassis())
    tracker.reset(np.full(3, 10.0))
    lo = np.array([[-0.02, -0.4, 20.0], [0.0, 0.2, 40.0], [0.01, 0.1, 30.0]])
    hi = np.array([[0.04, 0.2, 30.0], [0.02, 0.6, NO_LEAD_DISTANCE], [0.03, 0.3, 25.0]])
    pset = SampleSet(np.stack([lo], 1), lo, hi, NAMES, np.ones(3))
    y = np.array([[0.1, 0.0, 26.0], [0.01, 0.3, NO_LEAD_DISTANCE], [0.02, 0.9, 27.0]])
    paper = np.array([[0.03, -0.3, 21.0], [0.005, 0.55, 41.0], [0.02, 0.2, 30.0]])
    v = np.full(3, 10.0)

    def nominal(mode: str) -> np.ndarray:
        corr = RobustCorrector(inv, tracker, RobustConfig(nominal=mode))
        return corr.candidates(pset, y, v, v, nominal=paper).nominal

    np.testing.assert_array_equal(
        nominal("observation"),
        [[0.04, 0.0, 26.0], [0.01, 0.3, NO_LEAD_DISTANCE], [0.01, 0.1, 30.0]],
    )
    np.testing.assert_array_equal(nominal("paper"), paper)
    np.testing.assert_allclose(
        nominal("centre"),
        [[0.01, -0.1, 25.0], [0.01, 0.4, NO_LEAD_DISTANCE], [0.01, 0.1, 30.0]],
        rtol=0,
        atol=1e-15,
    )
    np.testing.assert_array_equal(
        nominal("paper_lateral"),
        [[0.03, -0.3, 26.0], [0.005, 0.55, NO_LEAD_DISTANCE], [0.02, 0.2, 30.0]],
    )
