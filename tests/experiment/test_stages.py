"""The experiment's files from saved runs: tables, summary.json, figures and the HTML report."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image

from percorr.contracts import BoundedErrorContract
from percorr.control import make_batch_controller
from percorr.experiment.corrected import CorrectedObserver
from percorr.experiment.evaluate import results_from_log, write_results_csv
from percorr.experiment.grid import select_scenarios
from percorr.experiment.report import ReportFigure, ReportTable, render_report
from percorr.experiment.runner import Observer, PerfectObs, run_closed_loop
from percorr.experiment.stages import (
    FIG3_SCENARIO,
    FIG4_SCENARIO,
    write_figures,
    write_tables,
)
from percorr.experiment.traces import load_trace, save_trace
from percorr.perception import LearnedObserver, load_perception
from percorr.rng import make_rng
from percorr.runtime.corrector import RuntimeCorrector
from percorr.runtime.invariant import load_invariant_set
from percorr.runtime.risk import RiskFunction
from percorr.sim.world import World

NAMES = [FIG4_SCENARIO, FIG3_SCENARIO]


def _corrected() -> CorrectedObserver:
    ppc = BoundedErrorContract(
        ("theta", "d_L", "d_F"), (0, 1, 2), (-0.02, -0.4, -2.0), (0.02, 0.4, 2.0), 20, make_rng(0)
    )
    corrector = RuntimeCorrector(ppc, load_invariant_set(), RiskFunction.paper())
    return CorrectedObserver(LearnedObserver(load_perception()), corrector)


def _save_runs(out: Path) -> None:
    scenarios = select_scenarios(NAMES)
    observers: list[tuple[str, Observer]] = [
        ("perfect", PerfectObs()),
        ("learned", LearnedObserver(load_perception())),
        ("corrected", _corrected()),
    ]
    for label, obs in observers:
        log = run_closed_loop(
            World(scenarios), make_batch_controller(["C3", "C1"]), obs, max_steps=30
        )
        rows = results_from_log(scenarios, log, label)
        write_results_csv(rows, out / "evaluate" / label / "results.csv")
        save_trace(log, NAMES, out / "evaluate" / label / "traces.npz")


def test_tables_summary_figures_and_report_from_saved_runs(tmp_path: Path) -> None:
    _save_runs(tmp_path)
    trace = load_trace(tmp_path / "evaluate" / "corrected" / "traces.npz")
    assert trace.names == tuple(NAMES) and trace.x.shape == (31, 2, 7)
    assert trace.extras["set_lower"].shape == (30, 2, 7)

    main = write_tables(tmp_path, ["default"], {"default": {"test_weathers": {"coverage": 0.9}}})
    on_disk = json.loads((tmp_path / "summary.json").read_text(encoding="utf-8"))
    assert on_disk["scenarios"] == 2 and on_disk["contract"] == "default"
    assert on_disk["conformance"]["test_weathers"]["coverage"] == 0.9
    assert main["unsafe_with_h"] == on_disk["unsafe_with_h"]
    table1 = (tmp_path / "tables" / "table1.csv").read_text(encoding="utf-8").splitlines()
    assert table1[0].startswith("weather,controller,T1 h,T1 M^-1")

    figures = list(write_figures(tmp_path))
    assert len(figures) == 3
    for path, caption in figures:
        with Image.open(path) as im:
            assert im.width > 200 and im.height > 100
        assert caption
    report = render_report(
        tmp_path / "report.html",
        summaries={"default": main},
        tables=[ReportTable("Table I", ["a", "b"], [["✓", "✗"]])],
        figures=[ReportFigure(p, c) for p, c in figures],
        files=["summary.json"],
    )
    html = report.read_text(encoding="utf-8")
    assert html.count("data:image/png;base64,") == 3
    assert '<td class="ok">✓</td>' in html and '<td class="bad">✗</td>' in html
    assert "33 / 45" in html  # the paper's column beside ours


def test_traces_keep_the_log_to_float32_precision(tmp_path: Path) -> None:
    scenarios = select_scenarios(["T3-W6-C1"])
    log = run_closed_loop(
        World(scenarios), make_batch_controller(["C1"]), PerfectObs(), max_steps=5
    )
    tr = load_trace(save_trace(log, ["T3-W6-C1"], tmp_path / "t.npz"))
    np.testing.assert_allclose(tr.x, log.x, rtol=1e-6)
    np.testing.assert_array_equal(tr.running, log.running)
    assert tr.steps("T3-W6-C1") == 5 and tr.time("T3-W6-C1")[-1] == 0.2


def test_one_scene_of_a_batch_is_filmed_from_the_batch_run(tmp_path: Path) -> None:
    from percorr.experiment.episode import Recorder, write_episode_files

    scenarios = select_scenarios(NAMES)
    world = World(scenarios)
    rec = Recorder(_corrected(), every=5, scale=2, scene=1)
    log = run_closed_loop(world, make_batch_controller(["C3", "C1"]), rec, max_steps=20)
    assert len(rec.images) == 4
    # camera (320 px at scale 2) with the corrected observer's lane-frame inset beside it
    assert rec.images[0].width > 320
    files = write_episode_files(world, log, rec, 1, "corrected", tmp_path)
    assert files.gif.name == f"{FIG3_SCENARIO}-corrected.gif"
    assert files.result.scenario == FIG3_SCENARIO and files.topdown.is_file()
    assert files.result.steps == int(log.running[:, 1].sum())
