"""Environment inference in the loop and its report: the corrected observer's optional record,
windows from saved traces, the report rows, CSV, figure and table."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from percorr.contracts import BoundedErrorContract
from percorr.contracts.environment import (
    EnvironmentConfig,
    EnvironmentEstimator,
    Windows,
    load_environment_estimator,
)
from percorr.control import make_batch_controller
from percorr.experiment.corrected import CorrectedObserver
from percorr.experiment.environment_report import (
    ENV_REPORT_COLUMNS,
    environment_report_items,
    environment_report_table,
    environment_rows,
    plot_environment,
    trace_windows,
    write_rows_csv,
)
from percorr.experiment.grid import select_scenarios
from percorr.experiment.runner import run_closed_loop
from percorr.experiment.traces import save_trace
from percorr.perception import LearnedObserver, load_perception
from percorr.rng import make_rng
from percorr.runtime.corrector import RuntimeCorrector
from percorr.runtime.environment import EnvironmentMonitor
from percorr.runtime.invariant import load_invariant_set
from percorr.runtime.risk import RiskFunction
from percorr.sim.weather import get_weather
from percorr.sim.world import World


def _small_estimator() -> EnvironmentEstimator:
    """A 4-observation, 0.1 s estimator (fills after 7 steps) fitted on random windows."""
    rng = make_rng(1)
    envs = np.array([[f, r, a] for f in (0, 50, 90) for r in (0, 90) for a in (-30, 40)], float)
    Y = rng.normal(size=(len(envs) * 5, 4, 3)) + np.array([0.0, 0.0, 40.0])
    Y[:, :, 1] *= np.repeat(0.05 + envs[:, 0] / 100, 5)[:, None]  # d_L jitter grows with fog
    E = np.repeat(envs, 5, axis=0)
    groups = np.repeat(np.arange(len(envs)), 5)
    return EnvironmentEstimator(EnvironmentConfig(window=4, spacing=0.1)).fit(Y, E, groups)


def _corrected(est: EnvironmentEstimator | None) -> CorrectedObserver:
    ppc = BoundedErrorContract(
        ("theta", "d_L", "d_F"),
        (0, 1, 2),
        (-0.03, -0.3, -1.5),
        (0.03, 0.3, 1.5),
        n_samples=20,
        rng=make_rng(0),
    )
    corrector = RuntimeCorrector(ppc, load_invariant_set(), RiskFunction.paper())
    monitor = EnvironmentMonitor(est, 0.05) if est is not None else None
    return CorrectedObserver(LearnedObserver(load_perception()), corrector, environment=monitor)


def test_the_environment_record_leaves_the_corrected_run_bit_identical() -> None:
    scenarios = select_scenarios(["T1-W2-C1", "T3-W6-C2"])
    est = _small_estimator()
    steps = 12  # the window (4 observations 2 steps apart) fills at step 7

    def run(env: EnvironmentEstimator | None) -> dict[str, np.ndarray]:
        log = run_closed_loop(
            World(scenarios),
            make_batch_controller(["C1", "C2"]),
            _corrected(env),
            seed=2,
            max_steps=steps,
        )
        return {"x": log.x, "y": log.y, "u": log.u, **log.extras}

    plain, with_env = run(None), run(est)
    assert not any(k.startswith("env_") for k in plain)
    for key, value in plain.items():
        np.testing.assert_array_equal(value, with_env[key])
    mean = with_env["env_mean"]
    assert mean.shape == (steps, 2, 3)
    assert np.isnan(mean[:6]).all() and np.isfinite(mean[6:]).all()
    assert set(np.unique(with_env["env_outside"][6:])) <= {0.0, 1.0}
    # the record is the estimate of h's own observations, 2 steps apart
    window = with_env["y_h"][10 - 2 * np.arange(3, -1, -1)].transpose(1, 0, 2)
    np.testing.assert_array_equal(est.predict(window).mean, mean[10])


def _fake_trace(tmp_path: Path) -> Path:
    from percorr.experiment.runner import EpisodeLog

    rng = make_rng(0)
    t, b = 200, 2
    y = rng.normal(size=(t, b, 3)) * [0.01, 0.1, 1.0] + [0.0, 0.0, 40.0]
    running = np.ones((t, b), dtype=bool)
    running[150:, 1] = False  # the second scene ends after 150 steps
    log = EpisodeLog(
        dt=0.05,
        x=np.zeros((t + 1, b, 7)),
        y=y,
        u=np.zeros((t, b, 3)),
        ego_pose=np.zeros((t + 1, b, 3)),
        lead_pose=np.zeros((t + 1, b, 3)),
        running=running,
        outcome=np.zeros(b, dtype=np.int64),
        end_time=np.zeros(b),
    )
    return save_trace(log, ["T1-W3-C1", "T2-W6-C2"], tmp_path / "traces.npz")


def test_trace_windows_are_formed_as_the_monitor_forms_them(tmp_path: Path) -> None:
    est = load_environment_estimator()
    win = trace_windows(_fake_trace(tmp_path), est, every=6)
    # windows end at steps 114, 120, ... while a scene runs: 15 for 200 steps, 6 for 150
    assert len(win) == 15 + 6
    w3 = win.take(win.episode == 0)
    np.testing.assert_allclose(w3.E[0], [75.0, 80.0, 30.0])  # W3's fog, rain, sun
    assert len(np.unique(win.groups)) == 2


def test_report_rows_csv_figure_and_table(tmp_path: Path) -> None:
    est = load_environment_estimator()
    win = trace_windows(_fake_trace(tmp_path), est)
    held = Windows(win.Y[:5], win.E[:5], win.groups[:5], win.episode[:5], win.start[:5])
    rows = list(environment_rows(est, [("D held-out", held), ("closed loop", win)]))
    assert [r.source for r in rows] == ["D LOWO", "D held-out", "closed loop", "closed loop"]
    loop = {r.weather: r for r in rows if r.source == "closed loop"}
    assert set(loop) == {"W3", "W6"} and loop["W3"].windows == 15
    w6 = get_weather("W6")
    assert loop["W6"].true == (w6.fog_density, w6.precipitation, w6.sun_altitude_angle)
    assert loop["W6"].true_outside == 1.0  # W6 lies outside the hull of CW01-CW20
    assert loop["W3"].true_outside == 0.0
    pred = est.predict(win.take(win.groups == 0).Y)
    assert loop["W3"].mae[0] == pytest.approx(np.abs(pred.mean[:, 0] - 75.0).mean())
    path = write_rows_csv(rows, tmp_path / "environment.csv")
    with path.open() as fh:
        got = list(csv.DictReader(fh))
    assert list(got[0]) == list(ENV_REPORT_COLUMNS) and len(got) == 4
    fig = plot_environment(path, tmp_path / "environment.png")
    assert fig.stat().st_size > 10_000
    table = environment_report_table(path)
    assert len(table.body) == 4 and table.header[4] == "MAE fog [%]"
    tables, figures = environment_report_items(tmp_path)
    assert tables[0].body == table.body and figures[0].path == fig
    assert environment_report_items(tmp_path / "none") == ([], [])
