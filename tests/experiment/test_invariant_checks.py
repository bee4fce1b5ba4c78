"""The checks of R (experiment/invariant_set/checks.py) report exactly what their arrays show.

Each check returns a summary and the arrays it was computed from; here every number of the
summary is recomputed from the arrays (and, for the one-step check, the arrays from the same
draws stepped again), so a check that miscounts, mislabels or steps the wrong states fails.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import binomtest

from percorr.control import ControllerMemory, make_controller
from percorr.errors import ConfigError
from percorr.experiment.grid import scenario_grid
from percorr.experiment.invariant_set import WorldStepper, check_one_step, sample_in_set
from percorr.experiment.invariant_set.checks import (
    InvarianceReport,
    _merge_memory,
    check_closed_loop,
    check_scenarios,
)
from percorr.rng import make_rng
from percorr.runtime.invariant import load_invariant_set
from percorr.sim.track import resolve_track
from percorr.sim.world import DT, OUTCOMES
from percorr.types import D_F, P_E, P_F, V_E, V_F

R = load_invariant_set()
W = R.vehicle_length


@pytest.mark.parametrize("near", [None, "lateral", "gap"])
def test_sample_in_set_draws_states_of_r_as_asked(near) -> None:
    """Kills: the rejection test inverted or loosened, the lateral shell and the gap redraw
    changed, ``p_F = d_F`` dropped, ``gap_max`` ignored."""
    x = sample_in_set(R, 300, make_rng(5), gap_max=40.0, near=near, shell=0.04)
    assert x.shape == (300, 7)
    lat, gap = R.margins(x)
    assert np.all(lat >= 0.0) and np.all(gap >= 0.0)
    assert np.all(x[:, P_E] == 0.0)
    np.testing.assert_array_equal(x[:, P_F], x[:, D_F])
    if near == "lateral":
        assert np.all(lat <= 0.04)
    elif near == "gap":
        assert np.all(gap <= 0.04 + 1e-12)
        assert gap.max() > 0.03  # uniform over the shell
    else:
        assert np.all(x[:, D_F] - W <= 40.0)
        assert lat.max() > 1.0 and gap.max() > 10.0  # deep inside too
    lo, hi = R.bounding_box()
    for col in (V_E, V_F):
        assert np.all((x[:, col] >= lo[col]) & (x[:, col] <= hi[col]))
    assert x[:, V_E].max() - x[:, V_E].min() > 10.0  # the speeds are spread
    np.testing.assert_array_equal(
        x, sample_in_set(R, 300, make_rng(5), gap_max=40.0, near=near, shell=0.04)
    )
    with pytest.raises(ConfigError, match="at least one"):
        sample_in_set(R, 0, make_rng(5))


@pytest.mark.parametrize("extreme", [False, True])
def test_one_step_check_counts_what_its_next_states_show(extreme: bool) -> None:
    """The reports are the counts of the returned next states, and those are the given draws
    stepped once (the draws repeated from the seed).

    Kills: any mutant of the draws (track, station, lead acceleration, integral, the extreme
    values), of the stepping (controller, track, ``v_f_max``) or of ``_report`` (counts, slack,
    worst margins, the interval) and of :class:`InvarianceReport`'s shares."""
    seen: list[tuple[str, int, int]] = []
    tracks = ("T1", "T3")
    reports, arrays = check_one_step(
        R,
        n=150,
        seed=4,
        controllers=("C2", "C3"),
        slack=0.01,
        lead_brake=6.0,
        lead_accel=2.0,
        tracks=tracks,
        near="gap",
        extreme=extreme,
        progress=lambda *a: seen.append(a),
    )
    assert seen == [("one-step check", 1, 2), ("one-step check", 2, 2)]
    assert set(reports) == {"C2", "C3"}
    # the draws, repeated
    rng = make_rng(4)
    x = sample_in_set(R, 150, rng, near="gap")
    track_idx = rng.integers(0, 2, size=150)
    lengths = np.array([resolve_track(t).length for t in tracks])
    x[:, P_E] = rng.uniform(0.0, 1.0, size=150) * lengths[track_idx]
    x[:, P_F] = x[:, P_E] + x[:, D_F]
    i_max = make_controller("C2").params.pid.integral_limit
    acc = rng.uniform(-6.0, 2.0, size=150)
    integral = rng.uniform(-i_max, i_max, size=150)
    if extreme:
        acc, integral = np.full(150, -6.0), np.full(150, i_max)
    np.testing.assert_array_equal(arrays["x"], x)
    np.testing.assert_array_equal(arrays["track"], track_idx.astype(float))
    stepper = WorldStepper()
    for c, rep in reports.items():
        xn = np.empty_like(x)
        for ti, t in enumerate(tracks):
            rows = np.flatnonzero(track_idx == ti)
            xn[rows] = stepper.step(
                x[rows], c, t, lead_accel=acc[rows], integral=integral[rows], v_f_max=30.0
            )
        np.testing.assert_array_equal(arrays[f"next_{c}"], xn)
        lat, gap = R.margins(xn)
        inside = int(np.sum((lat >= 0) & (gap >= 0)))
        inside_slack = int(np.sum((lat >= -0.01) & (gap >= -0.01)))
        ci = binomtest(inside, 150).proportion_ci(confidence_level=0.95)
        assert rep == InvarianceReport(
            c, 150, inside, inside_slack, 0.01, float(lat.min()), float(gap.min()),
            (float(ci.low), float(ci.high)),
        )  # fmt: skip
        assert rep.share == inside / 150 and rep.share_slack == inside_slack / 150
        d = rep.to_dict()
        assert d["share"] == rep.share and d["share_slack"] == rep.share_slack
        assert d["share_ci"] == [rep.share_ci[0], rep.share_ci[1]] and d["samples"] == 150
        if extreme:  # every lead brakes at lead_brake
            np.testing.assert_allclose(xn[:, V_F], np.maximum(x[:, V_F] - 6.0 * DT, 0.0))


def test_an_empty_report_has_no_share() -> None:
    rep = InvarianceReport("C1", 0, 0, 0, 0.02, 0.0, 0.0, (0.0, 1.0))
    assert np.isnan(rep.share) and np.isnan(rep.share_slack)


def test_closed_loop_check_counts_its_traces() -> None:
    """Kills: mutants of the summary (runs, never-left runs, shares, states, unsafe runs), of
    the start (gap up to 60 m, the state's speeds) and of the trace length."""
    summary, arrays = check_closed_loop(R, n=8, seconds=0.5, seed=3, controllers=("C1", "C3"))
    x0 = arrays["x0"]
    assert x0.shape == (8, 7) and np.all(R.contains(x0)) and np.all(x0[:, D_F] - W <= 60.0)
    assert np.all((x0[:, P_E] >= 0.0) & (x0[:, P_E] <= 150.0))
    np.testing.assert_allclose(x0[:, P_F], x0[:, P_E] + x0[:, D_F])
    steps = round(0.5 / DT)
    for c in ("C1", "C3"):
        traj, live = arrays[f"x_{c}"], arrays[f"alive_{c}"].astype(bool)
        assert traj.shape == (steps + 1, 8, 7) and live.shape == (steps + 1, 8)
        np.testing.assert_array_equal(traj[0], x0)
        assert live[0].all()
        inside = R.contains(traj)
        never = np.all(inside | ~live, axis=0)
        s = summary[c]
        assert s["runs"] == 8 and s["runs_never_left"] == int(never.sum())
        assert s["share_runs"] == never.mean()
        assert s["states"] == int(live.sum()) and s["states_inside"] == int((inside & live).sum())
        assert s["share_states"] == (inside & live).sum() / live.sum()
        assert s["unsafe_runs"] == 0
        # the lead of every run starts at the state's gap and speed
        assert np.all(traj[1, :, V_F] <= x0[:, V_F] + 1e-9)


def test_merge_memory_puts_each_part_in_its_rows() -> None:
    """Kills: mutants of ``_merge_memory`` (rows, dtypes, fields)."""
    a = ControllerMemory.initial(2, 11.0)
    b = ControllerMemory.initial(1, 22.0)
    merged = _merge_memory([(np.array([0, 2]), a), (np.array([1]), b)], 3)
    assert merged.set_speed.tolist() == [11.0, 22.0, 11.0]
    assert merged.lead_age.dtype == np.int64 and merged.steps.dtype == np.int64
    assert merged.curvature.dtype == np.float64 and merged.batch == 3


def test_scenario_check_summarises_its_traces() -> None:
    """Kills: mutants of ``check_scenarios`` (the alive mask, the per-controller columns, the
    counts and worst margins, the outcome names)."""
    summary, arrays = check_scenarios(R, seed=0)
    scenarios = scenario_grid()
    x, alive = arrays["x"], arrays["alive"].astype(bool)
    assert x.shape[1] == alive.shape[1] == 54 and alive[0].all()
    assert set(summary) == {"C1", "C2", "C3"}
    for c, s in summary.items():
        cols = [i for i, sc in enumerate(scenarios) if sc.controller == c]
        xs = x[:, cols][alive[:, cols]]
        lat, gap = R.margins(xs)
        assert s["states"] == xs.shape[0] > 18 * 100
        assert s["inside"] == int(np.sum((lat >= 0) & (gap >= 0))) == s["states"]
        assert s["worst_lateral"] == float(lat.min()) and s["worst_gap"] == float(gap.min())
        assert set(s["outcomes"]) <= set(OUTCOMES) and s["outcomes"] == sorted(s["outcomes"])
        assert "finished" in s["outcomes"]
