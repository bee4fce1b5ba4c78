"""The invariant set R: membership, files, the one-step map, and a quick computation."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from percorr.control import estimate_lane_curvature, estimate_lead_speed, make_controller
from percorr.control.lateral import CurvatureEstimatorParams
from percorr.control.longitudinal import LeadEstimatorParams
from percorr.errors import ConfigError
from percorr.experiment.invariant_set import (
    GridInvariantSet,
    InvariantConfig,
    check_one_step,
    check_scenarios,
    compute_invariant_set,
    consistent_start,
    load_invariant_set,
    one_step,
    save_invariant_set,
)
from percorr.runtime.invariant import InvariantSet
from percorr.sim.track import builtin_track
from percorr.types import D_F, D_L, P_E, P_F, STATE_DIM, THETA, V_E, V_F

W = 4.79


def _state(v_e=10.0, v_f=10.0, theta=0.0, d_l=0.0, d_f=40.0, p_e=0.0) -> np.ndarray:
    x = np.zeros(STATE_DIM)
    x[[P_E, V_E, V_F, THETA, D_L, D_F]] = p_e, v_e, v_f, theta, d_l, d_f
    x[P_F] = p_e + d_f
    return x


def _hand_set(gap_margin: float = 0.0) -> GridInvariantSet:
    """Lateral value 0.5 + |d| + 2|theta| sampled on a 5 x 5 grid, level 1.2; required gap
    1 + 0.5 v_E - 0.25 v_F (bilinear, so interpolation is exact)."""
    d_axis = np.linspace(-1.0, 1.0, 5)
    t_axis = np.linspace(-0.2, 0.2, 5)
    dd, tt = np.meshgrid(d_axis, t_axis, indexing="ij")
    lateral = 0.5 + np.abs(dd) + 2.0 * np.abs(tt)
    v_axis = np.linspace(0.0, 20.0, 5)
    ve, vf = np.meshgrid(v_axis, v_axis, indexing="ij")
    gap = np.maximum(1.0 + 0.5 * ve - 0.25 * vf, 0.0)
    return GridInvariantSet(
        d_axis, t_axis, lateral, 1.2, v_axis, v_axis, gap, gap_margin, W, {"note": "hand"}
    )


def test_contains_hand_made_points() -> None:
    r = _hand_set()
    assert isinstance(r, InvariantSet)
    x = np.stack(
        [
            _state(),  # centre: lateral 0.5, gap needed 1 + 5 - 2.5 = 3.5 m, has 35.21 m
            _state(d_l=0.6),  # lateral 1.1 <= 1.2
            _state(d_l=0.75),  # lateral 1.25 > 1.2
            _state(d_l=0.25, theta=0.1),  # lateral 0.5 + 0.25 + 0.2 = 0.95
            _state(theta=0.36),  # lateral 1.22
            _state(d_f=W + 3.49),  # gap 3.49 < 3.5
            _state(d_f=W + 3.51),
            _state(v_e=20.5),  # speed beyond the table
            _state(v_f=-0.1),
            _state(d_l=1.05),  # off the lateral grid
            _state(d_l=np.nan),
        ]
    )
    expected = [True, True, False, True, False, False, True, False, False, False, False]
    assert r.contains(x).tolist() == expected
    lat, gap = r.margins(x[:2])
    assert lat == pytest.approx([0.7, 0.1])
    assert gap == pytest.approx([40.0 - W - 3.5, 40.0 - W - 3.5])
    # bilinear reading of the tables, at points between nodes
    assert r.lateral(np.array([0.3]), np.array([-0.05])) == pytest.approx(0.5 + 0.3 + 0.1)
    assert r.required_gap(np.array([12.0]), np.array([13.0])) == pytest.approx(1 + 6 - 3.25)
    # leading shapes are kept; slack grows the set by metres of lateral value and gap
    assert r.contains(np.stack([x[:3], x[3:6]])).shape == (2, 3)
    assert r.contains(x[5], slack=0.02)
    assert not r.contains(x[2], slack=0.02)
    assert r.contains(x[2], slack=0.06)
    assert _hand_set(gap_margin=1.0).required_gap(np.array([0.0]), np.array([0.0]))[0] == 2.0


def test_bounding_box_contains_the_set() -> None:
    r = _hand_set()
    lo, hi = r.bounding_box()
    assert lo[V_E] == 0.0 and hi[V_E] == 20.0
    assert lo[D_F] == pytest.approx(W)  # the table reaches 0 m at v_E = 0, v_F = 20
    assert np.isinf(lo[P_E]) and np.isinf(hi[P_F])
    assert lo[D_L] <= -0.5 and hi[THETA] >= 0.1


def test_rejects_bad_tables() -> None:
    r = _hand_set()
    with pytest.raises(ConfigError, match="uniform"):
        GridInvariantSet(
            np.array([0.0, 0.1, 0.3]),
            r.theta_axis,
            r.lateral_value[:3],
            1.0,
            r.v_e_axis,
            r.v_f_axis,
            r.required_gap_table,
            0.0,
            W,
        )
    with pytest.raises(ConfigError, match="shape"):
        GridInvariantSet(
            r.d_axis,
            r.theta_axis,
            r.lateral_value[:, :4],
            1.0,
            r.v_e_axis,
            r.v_f_axis,
            r.required_gap_table,
            0.0,
            W,
        )
    with pytest.raises(ConfigError, match="lane departure"):
        GridInvariantSet(
            r.d_axis,
            r.theta_axis,
            r.lateral_value,
            1.75,
            r.v_e_axis,
            r.v_f_axis,
            r.required_gap_table,
            0.0,
            W,
        )


def test_save_load_roundtrip_and_corrupt_files(tmp_path: Path) -> None:
    r = _hand_set(gap_margin=0.25)
    path = save_invariant_set(r, tmp_path / "r.npz")
    back = load_invariant_set(path)
    np.testing.assert_array_equal(back.lateral_value, r.lateral_value)
    np.testing.assert_array_equal(back.required_gap_table, r.required_gap_table)
    assert back.gap_margin == 0.25 and back.metadata == {"note": "hand"}
    rng = np.random.default_rng(0)
    x = np.zeros((500, STATE_DIM))
    x[:, [V_E, V_F, THETA, D_L, D_F]] = rng.uniform(
        [0, 0, -0.3, -1.2, W], [21, 21, 0.3, 1.2, 30], size=(500, 5)
    )
    np.testing.assert_array_equal(back.contains(x), r.contains(x))

    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip file at all")
    with pytest.raises(ConfigError, match="cannot read"):
        load_invariant_set(garbage)
    with pytest.raises(ConfigError, match="not found"):
        load_invariant_set(tmp_path / "missing.npz")
    arrays = r.to_arrays()
    del arrays["required_gap"]
    np.savez(tmp_path / "partial.npz", **arrays)
    with pytest.raises(ConfigError, match="missing required_gap"):
        load_invariant_set(tmp_path / "partial.npz")
    arrays = r.to_arrays()
    arrays["format_version"] = np.array(99)
    np.savez(tmp_path / "future.npz", **arrays)
    with pytest.raises(ConfigError, match="format"):
        load_invariant_set(tmp_path / "future.npz")
    arrays = r.to_arrays()
    arrays["lateral_value"] = arrays["lateral_value"][:, :3]
    np.savez(tmp_path / "shape.npz", **arrays)
    with pytest.raises(ConfigError, match=r"shape\.npz: lateral_value has shape"):
        load_invariant_set(tmp_path / "shape.npz")
    arrays = r.to_arrays()
    arrays["metadata"] = np.array("{not json")
    np.savez(tmp_path / "meta.npz", **arrays)
    with pytest.raises(ConfigError, match="metadata"):
        load_invariant_set(tmp_path / "meta.npz")


def test_shipped_set_loads_and_is_sensible() -> None:
    r = load_invariant_set()
    start = _state(v_e=16.0, v_f=16.0, d_f=30.0)  # the grid scenarios' initial state
    bad = [
        _state(v_e=20.0, v_f=0.0, d_f=W + 5.0),  # cannot stop in 5 m from 20 m/s
        _state(d_l=1.72),  # beyond d_lim = 1.70 m
        _state(v_e=24.0, theta=0.35, d_l=1.0),  # heading out of the lane at speed
        _state(d_f=W),  # collision
    ]
    assert r.contains(np.stack([start, *bad])).tolist() == [True, False, False, False, False]
    assert r.lateral_level < 1.75
    check = r.metadata["check"]["one_step"]
    assert set(check) == {"C1", "C2", "C3"}
    assert all(c["samples"] >= 10_000 for c in check.values())
    json.dumps(r.metadata)


def test_consistent_start_memory_matches_the_state() -> None:
    track = builtin_track("T1")
    x = np.stack([_state(p_e=222.8, v_e=15.0, v_f=12.0, theta=0.05, d_l=-0.4, d_f=30.0)])
    start = consistent_start(x, "C2", track, integral=3.0)
    mem = start.memory
    kappa = track.curvature_at(np.array([222.8]))
    assert kappa[0] == pytest.approx(1.0 / 150.0)
    # the curvature estimator's next value is the lane curvature
    ctrl = make_controller("C2")
    nxt = estimate_lane_curvature(
        mem.curvature,
        x[:, THETA],
        mem.prev_theta,
        mem.prev_delta,
        x[:, V_E],
        np.array([True]),
        0.05,
        ctrl.params.wheelbase,
        CurvatureEstimatorParams(),
    )
    assert nxt == pytest.approx(kappa, abs=1e-12)
    # the lead-speed estimator's next value is v_F
    lead = estimate_lead_speed(
        x[:, D_F],
        np.array([True]),
        x[:, V_E],
        mem.prev_d_f,
        mem.lead_speed,
        mem.lead_age,
        0.05,
        LeadEstimatorParams(),
    )
    assert lead.speed == pytest.approx([12.0])
    assert mem.speed_integral[0] == 3.0 and mem.prev_speed[0] == 15.0
    # the chassis turns with the commanded wheel angle, at the state's speed
    assert np.hypot(start.ego[0, 3], start.ego[0, 4]) == pytest.approx(15.0)
    l_ = ctrl.params.wheelbase
    assert start.ego[0, 5] == pytest.approx(
        15.0 * np.cos(np.arctan(1.38 * np.tan(start.delta[0]) / l_)) * np.tan(start.delta[0]) / l_,
        rel=1e-3,
    )


def test_one_step_moves_the_lead_by_its_acceleration() -> None:
    x = np.stack([_state(p_e=50.0, v_f=10.0, d_f=40.0), _state(p_e=50.0, v_f=0.1, d_f=40.0)])
    xn = one_step(x, "C1", "T3", lead_accel=np.array([2.0, -8.0]))
    dt = 0.05
    assert xn[0, V_F] == pytest.approx(10.1)
    assert xn[0, P_F] == pytest.approx(90.0 + (10.0 + 0.5 * 2.0 * dt) * dt)
    assert xn[1, V_F] == 0.0  # stops inside the step
    assert xn[:, D_F] == pytest.approx(xn[:, P_F] - xn[:, P_E])
    # centred on a straight the ego stays centred and travels about v dt
    assert xn[:, D_L] == pytest.approx([0.0, 0.0], abs=1e-9)
    assert xn[:, P_E] - 50.0 == pytest.approx([0.5, 0.5], abs=0.02)


def test_quick_computation_is_invariant_and_deterministic() -> None:
    cfg = InvariantConfig.quick()
    res = compute_invariant_set(cfg)
    r = res.invariant_set
    assert res.stats["lateral_last_change"] < cfg.dp_tol
    assert res.stats["closure_residual"] < 1e-4
    assert np.all(r.required_gap_table >= res.traced_gap)  # the closure only raises
    assert np.all(np.diff(r.required_gap_table, axis=0) >= 0)  # more ego speed, more gap
    reports, arrays = check_one_step(r, n=2000, seed=7)
    for rep in reports.values():
        assert rep.samples == 2000
        assert rep.share_slack == 1.0  # the documented tolerance: R grown by 0.02 m
        assert rep.share >= 0.999
    assert np.all(r.contains(arrays["x"]))
    summary, _ = check_scenarios(r)
    for c in ("C1", "C2", "C3"):
        assert summary[c]["inside"] == summary[c]["states"] > 10_000
    again = compute_invariant_set(cfg).invariant_set
    np.testing.assert_array_equal(again.lateral_value, r.lateral_value)
    np.testing.assert_array_equal(again.required_gap_table, r.required_gap_table)


def test_config_validation() -> None:
    with pytest.raises(ConfigError, match="d_limit"):
        InvariantConfig(d_limit=1.8)
    with pytest.raises(ConfigError, match="lateral_pedals"):
        InvariantConfig(lateral_pedals=("coast",))
    with pytest.raises(ConfigError, match="theta_limit"):
        InvariantConfig(theta_limit=0.5, theta_max=0.45)


def test_cli_rejects_too_few_samples(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    from percorr.cli._app import run_app

    code = run_app(["invariant-set", "--out", str(tmp_path), "--samples", "500"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1, err
    assert err[0].startswith("error: ") and "at least 10000" in err[0]
    assert not (tmp_path / "invariant_set.npz").exists()
