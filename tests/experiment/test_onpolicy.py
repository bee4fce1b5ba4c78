"""On-policy rounds in percorr's world: the deployed loop's pairs, the rounds, the command."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from percorr.cli import app
from percorr.contracts import PairDataset
from percorr.errors import ConfigError
from percorr.experiment.collect import E_COLUMNS
from percorr.experiment.corrector_runs import development_grid
from percorr.experiment.onpolicy import (
    AccRoundsConfig,
    deployed_pairs,
    round_seeds,
    rounds_table,
    run_acc_rounds,
)
from percorr.experiment.runner import EpisodeLog
from percorr.rng import make_rng
from percorr.sim.weather import resolve_weather
from percorr.types import STATE_NAMES

Y3 = ("y_theta", "y_d_L", "y_d_F")


def _template(n: int = 400, episodes: int = 8, seed: int = 0) -> PairDataset:
    """Pairs in percorr collect's schema: y = the state's last columns plus noise."""
    rng = make_rng(seed)
    X = np.zeros((n, 7))
    X[:, 2] = rng.uniform(8.0, 20.0, n)
    X[:, 4] = rng.normal(0.0, 0.05, n)
    X[:, 5] = rng.normal(0.0, 0.4, n)
    X[:, 6] = rng.uniform(10.0, 80.0, n)
    Y = X[:, 4:7] + rng.normal(size=(n, 3)) * [0.02, 0.2, 2.0]
    E = np.zeros((n, len(E_COLUMNS)))
    groups = np.repeat(np.arange(episodes), n // episodes)
    info = {"track_ids": {"1": "T1", "2": "T2", "3": "T3"}}
    return PairDataset(Y, X, E, Y3, STATE_NAMES, E_COLUMNS, {}, info, groups)


def _log(t: int, b: int) -> EpisodeLog:
    x = np.arange((t + 1) * b * 7, dtype=np.float64).reshape(t + 1, b, 7)
    running = np.ones((t, b), dtype=bool)
    running[7:, 1] = False  # the second scene ends after 7 steps
    return EpisodeLog(
        dt=0.05,
        x=x,
        y=np.zeros((t, b, 3)),
        u=np.zeros((t, b, 3)),
        ego_pose=np.zeros((t + 1, b, 3)),
        lead_pose=np.zeros((t + 1, b, 3)),
        running=running,
        outcome=np.zeros(b, dtype=np.int64),
        end_time=np.zeros(b),
        extras={"y_h": x[:-1, :, 4:7] + 0.5},
    )


def test_deployed_pairs_are_hs_observations_of_the_running_steps_in_Ds_schema() -> None:
    scenes = [development_grid()[0], development_grid()[-1]]  # T1-CW06-C1, T3-CW01-C3
    log = _log(20, 2)
    pairs = deployed_pairs(scenes, log, _template(), log_every=3)
    # scene 0: steps 0, 3, ..., 18 (7 pairs); scene 1 runs steps 0-6: 0, 3, 6 (3 pairs)
    assert len(pairs) == 10 and pairs.groups is not None
    np.testing.assert_array_equal(pairs.groups, [0] * 7 + [1] * 3)
    np.testing.assert_array_equal(pairs.X[:7], log.x[0:19:3, 0])
    np.testing.assert_array_equal(pairs.X[7:], log.x[[0, 3, 6], 1])
    np.testing.assert_array_equal(pairs.Y, pairs.X[:, 4:7] + 0.5)  # y_h, not the state
    assert pairs.x_names == STATE_NAMES and pairs.e_names == E_COLUMNS
    np.testing.assert_array_equal(pairs.E[0, :-1], resolve_weather("CW06").params())
    np.testing.assert_array_equal(pairs.E[-1, :-1], resolve_weather("CW01").params())
    np.testing.assert_array_equal(pairs.E[:, -1], [1.0] * 7 + [3.0] * 3)  # D's track ids


def test_deployed_pairs_refuse_what_does_not_fit() -> None:
    scenes = development_grid()[:2]
    log = _log(10, 2)
    no_h = dataclasses.replace(log, extras={})
    with pytest.raises(ConfigError, match="y_h"):
        deployed_pairs(scenes, no_h, _template(), 2)
    wide = _template()
    wide = PairDataset(
        np.c_[wide.Y, wide.Y[:, :1]],
        wide.X,
        wide.E,
        (*Y3, "c_extra"),
        wide.x_names,
        wide.e_names,
        groups=wide.groups,
    )
    with pytest.raises(ConfigError, match="select D's y columns"):
        deployed_pairs(scenes, log, wide, 2)
    stopped = dataclasses.replace(log, running=np.zeros((10, 2), dtype=bool))
    with pytest.raises(ConfigError, match="no pairs"):
        deployed_pairs(scenes, stopped, _template(), 2)


def test_config_checks_and_round_seeds() -> None:
    for bad in ({"rounds": -1}, {"corrector": "valeu"}, {"seeds": 0}, {"column_scale": "x"}):
        with pytest.raises(ConfigError):
            AccRoundsConfig(**bad)  # type: ignore[arg-type]
    cfg = AccRoundsConfig(seeds=2, seed_base=10)
    assert round_seeds(cfg, 1) == [110, 111] and round_seeds(cfg, 2) == [210, 211]


def test_rounds_in_the_world_measure_each_contract_on_its_own_loop(tmp_path: Path) -> None:
    short = dataclasses.replace(development_grid()[0], timeout=2.0)
    cfg = AccRoundsConfig(rounds=1, epochs=2, log_every=5)
    data = _template()
    contract, records, safety = run_acc_rounds(data, [short], cfg, tmp_path)
    assert [r.round for r in records] == [1, 2]
    # 2 s = 40 steps, every 5th logged: 8 pairs per round's loop (if it ran to the end)
    assert all(0 < r.pairs <= 8 and r.episodes == 1 for r in records)
    assert records[0].data_pairs == len(data) + records[0].pairs
    assert [s["seeds"] for s in safety] == [[600], [700]]
    assert [len(s["safe_by_scene"]) for s in safety] == [1, 1]
    assert (tmp_path / "round_0.pt").is_file() and (tmp_path / "round_1.pt").is_file()
    payload = json.loads((tmp_path / "rounds.json").read_text(encoding="utf-8"))
    assert len(payload["rounds"]) == 2 and payload["scenarios"] == [short.name]
    first = payload["first_on_last_seeds"]  # round 0's contract on round 2's scene
    assert first["seeds"] == [700] and first["last_vs_first"]["pairs"] == 1
    assert 0 < first["closed_loop"]["n"] <= 8
    table = rounds_table(payload)
    assert "| 2 | round 1 |" in table and "| 2 | round 0 |" in table
    assert "McNemar" in table and "nan" not in table
    assert tuple(contract.x_names) == ("theta", "d_L", "d_F")


def test_the_command_says_what_is_wrong_in_one_line(tmp_path: Path) -> None:
    runner = CliRunner()
    res = runner.invoke(app, ["onpolicy", str(tmp_path / "none.parquet")])
    assert res.exit_code == 2 and res.stderr.strip().count("\n") == 0
    assert "data set not found" in res.stderr
    path = tmp_path / "D.parquet"
    _template().to_parquet(path)
    for args, msg in (
        (["--corrector", "valeu"], "unknown corrector"),
        (["--column-scale", "both"], "--column-scale"),
        (["--rounds", "-1"], "rounds must be"),
    ):
        res = runner.invoke(app, ["onpolicy", str(path), "--out", str(tmp_path), *args])
        assert res.exit_code == 2, args
        assert msg in res.stderr and res.stderr.strip().count("\n") == 0
