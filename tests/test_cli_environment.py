"""``percorr fit-env``, ``percorr env-report`` and ``percorr severity-map`` on the command line."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from percorr.cli._app import run_app
from percorr.contracts import PairDataset
from percorr.contracts.environment import ENV_FIELDS, EnvironmentEstimator
from percorr.rng import make_rng
from percorr.types import NO_LEAD_DISTANCE


def _collect_like(path: Path, spacing: float = 0.3) -> Path:
    """A file shaped like ``percorr collect`` output: 6 weathers x 2 episodes x 30 pairs."""
    rng = make_rng(4)
    table = np.array(
        [[0, 0, 50], [30, 60, -20], [90, 95, 10], [60, 10, -50], [10, 90, 80], [95, 40, 0]],
        dtype=float,
    )
    per, n_ep = 30, 12
    episode = np.repeat(np.arange(n_ep), per)
    weather = episode // 2
    fog = table[weather, 0] / 100
    Y = np.column_stack(
        [
            rng.normal(0, 0.005 + 0.05 * fog),
            rng.normal(0, 0.02 + 0.5 * fog),
            np.where(rng.random(episode.size) < 0.5 * fog, NO_LEAD_DISTANCE, 40.0),
        ]
    )
    ds = PairDataset(
        Y,
        rng.normal(size=(episode.size, 1)),
        np.column_stack([table[weather], (episode % 2) + 1.0]),
        ("y_theta", "y_d_L", "y_d_F"),
        ("d_L",),
        (*ENV_FIELDS, "track_id"),
    )
    ds.to_parquet(path, extra={"episode": episode, "time": np.tile(np.arange(per), n_ep) * spacing})
    return path


def test_fit_env_and_env_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = _collect_like(tmp_path / "D.parquet")
    est_path = tmp_path / "env.json"
    assert run_app(["fit-env", str(data), "--out", str(est_path), "--window", "10"]) == 0
    out = capsys.readouterr().out
    assert "leave-one-weather-out MAE: fog_density" in out
    est = EnvironmentEstimator.load(est_path)
    assert est.window == 10 and est.cv["environments"] == 6
    assert len(est.info["heldout_episodes"]) == 6  # one of each weather's two episodes
    code = run_app(
        [
            "env-report",
            "--out",
            str(tmp_path / "rep"),
            "--data",
            str(data),
            "--estimator",
            str(est_path),
            "--weathers",
            "",
            "--no-progress",
        ]
    )
    assert code == 0
    with (tmp_path / "rep" / "environment.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["source"] for r in rows] == ["D LOWO", "D held-out"]
    assert int(rows[1]["windows"]) == 6 * (30 - 10 + 1)
    assert (tmp_path / "rep" / "environment.png").is_file()


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["fit-env", "missing.parquet", "--out", "x.json"], "not found"),
        (["env-report", "--estimator", "missing.json", "--weathers", ""], "not found"),
        (["env-report", "--traces", "missing.npz"], "trace file not found"),
        (["env-report", "--pairs", "0"], "--pairs"),
        (["severity-map", "--base", "noon"], "unknown base"),
        (["severity-map", "--grid", "1"], "grid"),
        (["severity-map", "--contract", "nosuch"], "unknown shipped"),
        (["severity-map", "--backend", "spark"], "unknown backend"),
    ],
)
def test_user_errors_are_one_line_and_exit_2(
    argv: list[str], needle: str, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    code = run_app([*argv, "--out", str(tmp_path / "o")] if argv[0] != "fit-env" else argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1, err
    assert err[0].startswith("error: ") and needle in err[0]


def test_fit_env_refuses_pairs_at_another_spacing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = _collect_like(tmp_path / "D.parquet", spacing=0.2)
    assert run_app(["fit-env", str(data), "--out", str(tmp_path / "e.json")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "0.2 s apart" in err[0]
