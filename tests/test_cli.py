"""The command line: clear one-line errors with exit code 2, and the commands' outputs."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
from PIL import Image

from percorr.cli._app import run_app
from percorr.experiment.evaluate import read_results_csv


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["render", "--tracks", "T9"], "unknown track"),
        (["render", "--weathers", "W1,X"], "weather"),
        (["render", "--gap", "500"], "--gap"),
        (["render", "--scale", "99"], "--scale"),
        (["render", "--gapp", "3"], "No such option"),
        (["nosuch"], "No such command"),
        (["evaluate", "--scenarios", "T1-W1-C9"], "unknown scenario"),
        (["evaluate", "--observer", "psychic"], "unknown observer"),
        (["evaluate", "--observer", "perfect", "--contract", "default"], "only to --observer"),
        (["evaluate", "--observer", "corrected", "--contract", "nosuch"], "unknown shipped"),
        (["evaluate", "--observer", "corrected", "--contract", "missing.pt"], "not found"),
        (["episode", "--controller", "C7"], "unknown controller"),
        (["episode", "--contract", "default"], "--contract applies only to --observer corrected"),
        (["evaluate", "--observer", "corrected", "--corrector", "vlaue"], "unknown corrector"),
        (["evaluate", "--corrector", "value"], "--corrector applies only to --observer corrected"),
        (["evaluate", "--observer", "learned", "--monitor"], "--monitor applies only"),
        (["episode", "--observer", "corrected", "--corrector", "best"], "unknown corrector"),
        (["episode", "--corrector", "robust", "--monitor"], "apply only to --observer corrected"),
        (["episode", "--observer", "corrected", "--contract", "nosuch"], "unknown shipped"),
        (["bench", "--only", "nothing"], "unknown benchmark group"),
        (["reproduce", "--jobs", "0"], "--jobs"),
    ],
)
def test_user_errors_are_one_line_and_exit_2(
    argv: list[str], needle: str, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    code = run_app([*argv, *(["--out", str(tmp_path / "o.png")] if argv[0] == "render" else [])])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1, err  # one line, nothing before it
    assert err[0].startswith("error: ")
    assert needle in err[0]


def test_malformed_track_toml(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 'x'\n[[segments]\n")
    code = run_app(["render", "--tracks", str(bad), "--out", str(tmp_path / "s.png")])
    assert code == 2
    assert "bad.toml" in capsys.readouterr().err


def test_render_writes_the_sheet(tmp_path: Path) -> None:
    out = tmp_path / "sheet.png"
    assert (
        run_app(
            [
                "render",
                "--tracks",
                "T1,T3",
                "--weathers",
                "W1,W6",
                "--out",
                str(out),
                "--scale",
                "1",
            ]
        )
        == 0
    )
    img = Image.open(out)
    assert img.width > 2 * 160 and img.height > 2 * 80


def test_evaluate_subset_writes_csv(tmp_path: Path) -> None:
    code = run_app(["evaluate", "--scenarios", "T1-W6-C1,T3-W1-C3", "--out", str(tmp_path)])
    assert code == 0
    rows = list(csv.DictReader((tmp_path / "results.csv").open()))
    assert [r["scenario"] for r in rows] == ["T1-W6-C1", "T3-W1-C3"]
    for col in ("safe", "finished", "violation", "time_to_finish", "min_gap", "max_abs_d_L"):
        assert col in rows[0]


def test_episode_writes_gif_and_topdown(tmp_path: Path) -> None:
    code = run_app(
        ["episode", "--track", "T2", "--weather", "W4", "--out", str(tmp_path), "--every", "10"]
    )
    assert code == 0
    gif = Image.open(tmp_path / "T2-W4-C1-perfect.gif")
    assert gif.n_frames > 50
    assert (tmp_path / "T2-W4-C1-perfect-topdown.png").stat().st_size > 10_000


def test_episode_corrected_with_a_named_contract(tmp_path: Path) -> None:
    # h leaves the lane within seconds in W1 (also when corrected), so this run is short.
    argv = ["episode", "--weather", "W1", "--observer", "corrected", "--contract", "default"]
    assert run_app([*argv, "--out", str(tmp_path), "--every", "5"]) == 0
    gif = Image.open(tmp_path / "T1-W1-C1-corrected.gif")
    assert gif.n_frames >= 5
    assert (tmp_path / "T1-W1-C1-corrected-topdown.png").exists()


def test_render_learned_overlays_perception(tmp_path: Path) -> None:
    plain, learned = tmp_path / "a.png", tmp_path / "b.png"
    base = ["render", "--tracks", "T3", "--weathers", "W6", "--scale", "2"]
    assert run_app([*base, "--out", str(plain)]) == 0
    assert run_app([*base, "--out", str(learned), "--learned"]) == 0
    a, b = Image.open(plain), Image.open(learned)
    assert a.size == b.size
    assert a.tobytes() != b.tobytes()  # the box and the fitted lanes are drawn


def test_evaluate_custom_scenario_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec = tmp_path / "mine.toml"
    spec.write_text(
        '[[scenario]]\nname = "stop-ahead"\ntrack = "T3"\nweather = "W6"\ncontroller = "C2"\n'
        "gap = 60.0\nego_speed = 18.0\n"
        "[scenario.lead]\ncruise_speed = 15.0\n"
        "events = [{start_time = 3.0, target_speed = 0.0, decel = 7.0, hold = 4.0}]\n"
    )
    assert run_app(["evaluate", "--scenario-file", str(spec), "--out", str(tmp_path)]) == 0
    (row,) = list(csv.DictReader((tmp_path / "results.csv").open()))
    assert row["scenario"] == "stop-ahead" and row["controller"] == "C2"
    assert row["violation"] == "none" and row["safe"] == "True"
    assert 4.79 < float(row["min_gap"]) < 30.0  # it really had to brake for a stopped lead
    assert "safe and finished: 1/1" in capsys.readouterr().out


SHORT_RUNS = """
[[scenario]]
name = "curve-fog"
track = "T1"
weather = "W3"
controller = "C1"
timeout = 3.0

[[scenario]]
name = "straight-rain"
track = "T3"
weather = "W2"
controller = "C3"
timeout = 3.0
"""


def test_evaluate_with_another_corrector_gives_what_evaluate_correctors_gives(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The robust corrector behind the monitor (its own controller and fallback mode), on two
    scenarios of 3 s: the same rows as run_corrector, in evaluate/<label> by default."""
    from percorr.experiment.corrector_runs import run_corrector
    from percorr.sim.scenario import load_scenarios_toml

    spec = tmp_path / "short.toml"
    spec.write_text(SHORT_RUNS)
    monkeypatch.chdir(tmp_path)
    argv = ["evaluate", "--observer", "corrected", "--corrector", "robust", "--monitor"]
    assert run_app([*argv, "--scenario-file", str(spec)]) == 0
    got = read_results_csv(tmp_path / "results/evaluate/corrected-robust-monitor/results.csv")
    _, path = run_corrector(
        "robust",
        tmp_path / "reference",
        monitor=True,
        scenarios=load_scenarios_toml(spec),
        progress=False,
    )
    assert got == read_results_csv(path)
    assert {r["observer"] for r in got} == {"corrected-robust-monitor"}
    assert all(r["fallback_rate"] != "nan" for r in got)


def test_episode_with_another_corrector_names_its_files_by_the_label(tmp_path: Path) -> None:
    # h leaves the lane within seconds in W1, so this run is short.
    argv = ["episode", "--weather", "W1", "--observer", "corrected", "--corrector", "robust"]
    assert run_app([*argv, "--monitor", "--out", str(tmp_path), "--every", "10"]) == 0
    gif = Image.open(tmp_path / "T1-W1-C1-corrected-robust-monitor.gif")
    assert gif.n_frames >= 2  # one frame every 10 steps until h leaves the lane
    assert gif.size[0] > 2 * gif.size[1]  # the set's inset beside the 2:1 camera frame
    assert (tmp_path / "T1-W1-C1-corrected-robust-monitor-topdown.png").exists()


def test_the_cli_knows_every_corrector_of_the_corrected_loop() -> None:
    from percorr.experiment.loops import CORRECTORS
    from percorr.experiment.observers import CORRECTOR_CHOICES

    assert CORRECTOR_CHOICES == CORRECTORS
