"""The checks of R (experiment/invariant_set/checks.py) do what their docstrings promise.

Complements test_invariant_checks.py (which recounts each summary from the check's own arrays):
here the documented defaults are compared with explicit calls, the counts of ``_report`` are
checked on hand-built states with exact margins (on the boundary of R and of R grown by the
slack), and the closed-loop check is recomputed independently, one run at a time in its own
world, from the recipe of its docstring (sample, track, station, PID integral, one lead brake
event held 3 s), on the shipped R and on a permissive set whose runs collide and leave it.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest
from scipy.stats import binomtest

from percorr.control import ControllerMemory, make_controller
from percorr.errors import ConfigError
from percorr.experiment.grid import scenario_grid
from percorr.experiment.invariant_set import check_one_step, checks, consistent_start, sample_in_set
from percorr.experiment.invariant_set.checks import _merge_memory, _report, check_closed_loop
from percorr.perception.perfect import perfect_observer
from percorr.rng import make_rng
from percorr.runtime.invariant import GridInvariantSet, load_invariant_set
from percorr.sim.lead import LeadEvent, LeadProfile
from percorr.sim.scenario import Scenario
from percorr.sim.track import resolve_track
from percorr.sim.world import COLLISION, DT, LANE_DEPARTURE, World
from percorr.types import D_F, D_L, P_E, P_F, V_E, V_F, FloatArray

R = load_invariant_set()
W = R.vehicle_length
TRACKS = ("T1", "T2", "T3")


def _permissive_set(gap_margin: float) -> GridInvariantSet:
    """R's lateral part with no required gap beyond ``gap_margin``, on coarse speed axes:
    states near a braking lead are in it, so closed loops from it collide or leave it."""
    return GridInvariantSet(
        R.d_axis,
        R.theta_axis,
        R.lateral_value,
        R.lateral_level,
        np.array([0.0, 12.0, 24.0]),
        np.array([0.0, 15.0, 30.0]),
        np.zeros((3, 3)),
        gap_margin,
        W,
    )


# ------------------------------------------------------------------------------ sample_in_set
def test_sample_in_set_defaults_and_a_single_sample() -> None:
    """Fails if the default ``gap_max=100`` or ``shell=0.05`` changes, if ``n=1`` is refused, or
    if the rejection test keeps only states a metre or more inside R's gap edge."""
    x = sample_in_set(R, 3000, make_rng(1))
    _, gap = R.margins(x)
    bumper = x[:, D_F] - W
    assert np.all(bumper <= 100.0) and bumper.max() > 99.0
    assert gap.min() < 0.5  # uniform in R: its gap edge included
    edge = sample_in_set(R, 400, make_rng(2), near="lateral")
    lat_e, _ = R.margins(edge)
    assert np.all((lat_e >= 0.0) & (lat_e <= 0.05)) and lat_e.max() > 0.045
    one = sample_in_set(R, 1, make_rng(3))
    assert one.shape == (1, 7) and R.contains(one).all()


def test_sample_in_an_empty_set_says_so() -> None:
    """An R with no lateral node inside R_lat has an infinite bounding box: sampling it is the
    checks' ConfigError asking whether it is empty, not numpy's OverflowError."""
    empty = GridInvariantSet(
        R.d_axis,
        R.theta_axis,
        R.lateral_value + 10.0,  # every node above the level
        R.lateral_level,
        R.v_e_axis,
        R.v_f_axis,
        R.required_gap_table,
        R.gap_margin,
        W,
    )
    with pytest.raises(ConfigError, match=r"^could not sample the invariant set: no \(d_L"):
        sample_in_set(empty, 10, make_rng(0))


# ------------------------------------------------------------------------------ check_one_step
def test_one_step_defaults_are_the_documented_ones() -> None:
    """Fails if a default of ``check_one_step`` changes (seed 0, slack 0.02 m, lead braking up to
    8 m/s^2 and accelerating up to 3.5 m/s^2, no extreme disturbance), or if it needs more than
    one controller."""
    kw: dict[str, Any] = {"n": 120, "controllers": ("C1",), "tracks": ("T3",)}
    reports, arrays = check_one_step(R, **kw)
    explicit = check_one_step(
        R, **kw, seed=0, slack=0.02, lead_brake=8.0, lead_accel=3.5, near=None, extreme=False
    )
    assert reports == explicit[0] and reports["C1"].slack == 0.02
    for key, value in explicit[1].items():
        np.testing.assert_array_equal(arrays[key], value)
    np.testing.assert_array_equal(
        arrays["x"][:, [V_E, V_F]], sample_in_set(R, 120, make_rng(0))[:, [V_E, V_F]]
    )
    # the lead accelerations, read back from its speeds: within [-8, 3.5], not all braking
    v0, v1 = arrays["x"][:, V_F], arrays["next_C1"][:, V_F]
    free = (v1 > 0.0) & (v1 < 30.0)
    acc = (v1 - v0)[free] / DT
    assert acc.min() >= -8.0 - 1e-9 and acc.max() <= 3.5 + 1e-9
    assert acc.min() < -7.0 and acc.max() > 2.5


def test_one_step_keeps_the_lead_below_the_top_speed_of_r() -> None:
    """Fails if the lead's speed is no longer capped at R's largest ``v_F`` (``v_f_max``)."""
    _, arrays = check_one_step(
        R, n=200, seed=2, controllers=("C2",), tracks=("T2",), lead_accel=20.0
    )
    v1 = arrays["next_C2"][:, V_F]
    assert np.all(v1 <= R.v_f_axis[-1]) and np.any(v1 == R.v_f_axis[-1])


# ------------------------------------------------------------------------------ _report
def _toy_set() -> GridInvariantSet:
    """Lateral value ``|d_L|`` (exact at the nodes -1, 0, 1 and midway), level 0.5 m; required
    gap 0, W = 4 m: margins are exact binary fractions."""
    return GridInvariantSet(
        np.array([-1.0, 0.0, 1.0]),
        np.array([-0.5, 0.5]),
        np.array([[1.0, 1.0], [0.0, 0.0], [1.0, 1.0]]),
        0.5,
        np.array([0.0, 10.0, 20.0]),
        np.array([0.0, 10.0, 20.0]),
        np.zeros((3, 3)),
        0.0,
        4.0,
    )


def test_report_counts_states_on_the_edges_of_r_and_of_its_slack() -> None:
    """Margins ``(lateral, gap)``: (0, 0) on R's edge, (0.25, -0.25) and (-0.25, 1) on the edge
    of R grown by slack 0.25, (-0.5, 1) and (0.5, -0.5) outside both.

    Fails if ``inside`` or ``inside_slack`` use ``or``, strict inequalities or ``+slack``."""
    q = _toy_set()
    x = np.zeros((5, 7))
    x[:, V_E], x[:, V_F] = 5.0, 5.0
    x[:, D_L] = [0.5, 0.25, 0.75, -1.0, 0.0]
    x[:, D_F] = [4.0, 3.75, 5.0, 5.0, 3.5]
    lat, gap = q.margins(x)
    np.testing.assert_array_equal(lat, [0.0, 0.25, -0.25, -0.5, 0.5])
    np.testing.assert_array_equal(gap, [0.0, -0.25, 1.0, 1.0, -0.5])
    rep = _report(q, "C2", x, 0.25)
    assert (rep.inside, rep.inside_slack) == (1, 3)
    assert rep.inside == q.contains(x).sum() and rep.inside_slack == q.contains(x, 0.25).sum()
    ci = binomtest(1, 5).proportion_ci(confidence_level=0.95)
    assert rep.share_ci == (float(ci.low), float(ci.high))
    assert (rep.worst_lateral, rep.worst_gap, rep.samples) == (-0.5, -0.5, 5)


# ------------------------------------------------------------------------------ _merge_memory
def test_merge_memory_keeps_fractional_fields() -> None:
    """Fails if the float fields are merged into integer arrays (truncated)."""
    x = sample_in_set(R, 3, make_rng(4))
    trk = resolve_track("T1")
    a = consistent_start(x[:2], "C1", trk, np.array([0.3, -0.7])).memory
    b = consistent_start(x[2:], "C1", trk, np.array([1.9])).memory
    merged = _merge_memory([(np.array([0, 2]), a), (np.array([1]), b)], 3)
    for name in ControllerMemory.__dataclass_fields__:
        got, pa, pb = getattr(merged, name), getattr(a, name), getattr(b, name)
        np.testing.assert_array_equal(got, [pa[0], pb[0], pa[1]])
    np.testing.assert_array_equal(merged.speed_integral, [0.3, 1.9, -0.7])


# ------------------------------------------------------------------------------ check_closed_loop
def _closed_loop_by_hand(
    rset: GridInvariantSet,
    n: int,
    seconds: float,
    seed: int,
    controllers: tuple[str, ...],
    lead_brake: float,
) -> tuple[FloatArray, dict[str, tuple[FloatArray, np.ndarray, np.ndarray]]]:
    """The docstring's recipe, each run alone in its own world: ``x0`` and per controller the
    traces ``(T+1, n, 7)``, the alive mask and the outcomes."""
    rng = make_rng(seed)
    x0 = sample_in_set(rset, n, rng, gap_max=60.0)
    track = rng.integers(0, 3, size=n)
    x0[:, P_E] = rng.uniform(0.0, 150.0, size=n)
    x0[:, P_F] = x0[:, P_E] + x0[:, D_F]
    i_max = make_controller("C1").params.pid.integral_limit
    integral = rng.uniform(-i_max, i_max, size=n)
    t_brake = rng.uniform(0.0, 3.0, size=n)
    decel = rng.uniform(1.0, lead_brake, size=n)
    target = rng.uniform(0.0, 1.0, size=n) * x0[:, V_F]
    out = {}
    for c in controllers:
        trajs, lives, outcomes = [], [], []
        for i in range(n):
            lead = LeadProfile(
                cruise_speed=min(float(x0[i, V_F]), float(rset.v_f_axis[-1])),
                events=(LeadEvent(float(t_brake[i]), float(target[i]), float(decel[i]), 3.0),),
            )
            world = World([Scenario(name="run", track=TRACKS[track[i]], lead=lead)])
            world.reset(0)
            start = consistent_start(x0[i : i + 1], c, world.tracks[0], integral[i : i + 1])
            world.ego = start.ego
            world.lead_s = x0[i : i + 1, P_F].copy()
            world.lead_v = x0[i : i + 1, V_F].copy()
            memory, ctrl = start.memory, make_controller(c)
            xs, live = [x0[i : i + 1].copy()], [True]
            for _ in range(round(seconds / DT)):
                x = xs[-1]
                u, memory = ctrl.act(perfect_observer(x), np.maximum(x[:, V_E], 0.0), memory, DT)
                was_running = not world.done[0]
                world.step(u)
                xs.append(world.x)
                live.append(was_running)
            trajs.append(np.concatenate(xs))
            lives.append(live)
            outcomes.append(int(world.outcome[0]))
        out[c] = (np.stack(trajs, axis=1), np.array(lives).T, np.array(outcomes))
    return x0, out


def _assert_closed_loop_as_by_hand(rset: GridInvariantSet, **kw: Any) -> dict[str, dict[str, Any]]:
    summary, arrays = check_closed_loop(rset, **kw)
    args = {"n": 300, "seconds": 10.0, "seed": 0, "lead_brake": 8.0, **kw}
    x0, runs = _closed_loop_by_hand(
        rset, args["n"], args["seconds"], args["seed"], args["controllers"], args["lead_brake"]
    )
    np.testing.assert_array_equal(arrays["x0"], x0)
    assert set(summary) == set(args["controllers"])
    for c, (traj, live, outcome) in runs.items():
        np.testing.assert_array_equal(arrays[f"x_{c}"], traj)
        np.testing.assert_array_equal(arrays[f"alive_{c}"], live.astype(np.float64))
        inside = rset.contains(traj)
        never_left = [bool(np.all(inside[live[:, i], i])) for i in range(traj.shape[1])]
        assert summary[c] == {
            "runs": traj.shape[1],
            "runs_never_left": sum(never_left),
            "share_runs": sum(never_left) / traj.shape[1],
            "states": int(live.sum()),
            "states_inside": int(inside[live].sum()),
            "share_states": float(inside[live].sum() / live.sum()),
            "unsafe_runs": int(np.isin(outcome, (COLLISION, LANE_DEPARTURE)).sum()),
        }
    return summary


def test_closed_loop_defaults_match_the_recipe() -> None:
    """The defaults (10 s, seed 0, lead braking in [1, 8] m/s^2) and a single controller; the
    four runs fall on T1 (one run) and T3 (three), none on T2, one starts below 1 m/s. The
    first 3 s are recomputed by hand (every lead has begun braking by then).

    Fails if a default changes, if the rows of a track are skipped (a track with one run, an
    empty track stopping the loop), if the controller sees ``v_E`` clipped at 1 m/s, if the
    lead's hold is not 3 s."""
    summary, arrays = check_closed_loop(R, n=4, controllers=("C1",))
    x0, runs = _closed_loop_by_hand(R, 4, 3.0, 0, ("C1",), 8.0)
    np.testing.assert_array_equal(arrays["x0"], x0)
    traj, live, _ = runs["C1"]
    assert arrays["x_C1"].shape == (201, 4, 7)
    np.testing.assert_array_equal(arrays["x_C1"][:61], traj)
    np.testing.assert_array_equal(arrays["alive_C1"][:61], live)
    assert summary["C1"]["states"] == 4 * 201 and summary["C1"]["runs_never_left"] == 4
    # the lead holds its target 3 s, then resumes (three of the four runs within the 10 s)
    v_f = arrays["x_C1"][:, :, V_F]
    resumed = v_f[-1] > v_f.min(axis=0) + 1.0
    held = np.sum(np.abs(v_f - v_f.min(axis=0)) < 1e-9, axis=0)
    assert resumed.sum() == 3 and np.all(np.isin(held[resumed], (3.0 / DT, 3.0 / DT + 1)))


@pytest.mark.parametrize(
    ("rset", "seed", "expect"),
    [
        (R, 3, None),  # T1, T2, T2, T3; a lead at 29.2 m/s
        (_permissive_set(1.0), 5, "collide"),
        (_permissive_set(3.0), 2, "leave"),
    ],
)
def test_closed_loop_matches_the_recipe(
    rset: GridInvariantSet, seed: int, expect: str | None
) -> None:
    """Fails on any change of the draws (station in [0, 150] m, PID integral in +-I_max, brake
    time in [0, 3] s, rate in [1, lead_brake], target in [0, v_F]), of the lead (cruise speed
    capped at R's top ``v_F``, hold 3 s), of the start (track, integral), of the alive mask
    (a run counts up to the state its last step reached, the colliding one too) and of the
    summary (never-left runs, states inside, unsafe runs); the permissive sets give runs that
    collide and runs that leave the set."""
    kw: dict[str, Any] = {"n": 4 if rset is R else 6, "seconds": 3.0, "seed": seed}
    if rset is R:
        kw.update(seconds=2.0, controllers=("C3",), lead_brake=5.0)
    else:
        kw.update(controllers=("C1",))
    summary = _assert_closed_loop_as_by_hand(rset, **kw)
    for s in summary.values():
        if expect == "collide":
            assert s["unsafe_runs"] >= 1 and s["states"] < 6 * 61
        elif expect == "leave":
            assert s["unsafe_runs"] == 0 and s["states"] == 6 * 61
            assert s["runs_never_left"] < 6 and s["states_inside"] < s["states"]
        else:
            assert s["runs_never_left"] == 4 and s["unsafe_runs"] == 0


# ------------------------------------------------------------------------------ check_scenarios
def test_scenario_check_counts_states_on_the_edge_as_inside(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Three grid scenarios (one per controller) cut to 2 s, judged by a set whose lateral margin
    is exactly 0 everywhere on its grid and whose gap requirement is the median visited ``d_F``:
    about half the states are inside, some within 1 m of the gap edge, one on it.

    Fails if ``inside`` uses ``or``, a strict lateral or gap test or a 1 m threshold."""
    grid = scenario_grid()
    short = [dataclasses.replace(grid[i], timeout=2.0) for i in (0, 1, 2)]
    assert [sc.controller for sc in short] == ["C1", "C2", "C3"]
    monkeypatch.setattr(checks, "scenario_grid", lambda: short)
    first, arrays = checks.check_scenarios(R)
    x, alive = arrays["x"], arrays["alive"].astype(bool)
    edge = GridInvariantSet(
        np.array([-1.7, 0.0, 1.7]),
        np.array([-0.5, 0.0, 0.5]),
        np.zeros((3, 3)),
        0.0,
        R.v_e_axis,
        R.v_f_axis,
        np.zeros(R.required_gap_table.shape),
        float(np.median(x[alive][:, D_F])),
        0.0,
    )
    summary, _ = checks.check_scenarios(edge)
    for i, c in enumerate(("C1", "C2", "C3")):
        xs = x[:, i][alive[:, i]]
        lat, gap = edge.margins(xs)
        assert np.all(lat == 0.0) and np.any(gap < 0.0) and np.any((gap >= 0.0) & (gap < 1.0))
        assert summary[c]["inside"] == int(edge.contains(xs).sum()) < summary[c]["states"]
        assert summary[c]["states"] == first[c]["states"] == xs.shape[0]
    assert np.any(edge.margins(x[alive])[1] == 0.0)  # the median state is on the gap edge
