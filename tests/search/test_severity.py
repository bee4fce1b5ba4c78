"""The severity map: its weathers, scenarios and batches, a small resumable sweep, the figure and
the report items."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

from percorr.contracts import make_estimator, save_contract
from percorr.errors import ConfigError
from percorr.experiment.severity_report import (
    CELL_CLASSES,
    Cell,
    cell_table,
    read_severity_csv,
    severity_report_items,
    severity_summary,
)
from percorr.rng import make_rng
from percorr.search.severity import (
    SeverityConfig,
    run_severity_map,
    severity_jobs,
    severity_levels,
    severity_scenarios,
    severity_weather,
)
from percorr.sim.weather import load_weather_toml
from percorr.studies.synthetic import make_synthetic_dataset


@pytest.fixture(scope="module")
def contract_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    ds = make_synthetic_dataset(300, make_rng(0), no_lead_share=0.2).select_state(
        ["theta", "d_L", "d_F"]
    )
    est = make_estimator("cqr", "fast", epochs=3, n_samples=16)
    est.fit(ds.Y[:200], ds.X[:200], rng=make_rng(1), y_names=ds.y_names, x_names=ds.x_names)
    est.conformalize(ds.Y[200:], ds.X[200:], confidence_level=0.9)
    path = tmp_path_factory.mktemp("contract") / "tiny.pt"
    save_contract(est, path)
    return path


def test_weathers_levels_and_scenarios(tmp_path: Path) -> None:
    assert severity_levels(8) == (0.0, 14.3, 28.6, 42.9, 57.1, 71.4, 85.7, 100.0)
    w = severity_weather("dusk", 42.9, 71.4)
    assert (w.fog_density, w.precipitation, w.wetness, w.precipitation_deposits) == (
        42.9,
        71.4,
        71.4,
        35.7,
    )
    assert w.sun_altitude_angle == 7.0 and w.name == "dusk-F042.9-R071.4"
    config = SeverityConfig(grid=3, tracks=("T1", "T2"), controllers=("C1",), batch_size=4)
    scs = severity_scenarios(config, tmp_path)
    assert len(scs) == 3 * 3 * 2
    assert [s.name for s in scs[:3]] == [
        "F000.0-R000.0-T1-C1",
        "F000.0-R000.0-T2-C1",
        "F000.0-R050.0-T1-C1",
    ]
    assert [s.seed for s in scs] == list(range(18))
    back = load_weather_toml(scs[-1].weather)
    assert back == severity_weather("day", 100.0, 100.0)
    jobs = severity_jobs(config, scs)
    assert [len(j.scenarios) for j in jobs] == [4, 4, 4, 4, 2]
    # the weather files travel with the jobs; their keys follow the content, not the folder
    assert all(len(j.files) == 2 for j in jobs[:4])
    moved = severity_jobs(config, severity_scenarios(config, tmp_path / "elsewhere"))
    from percorr.search.backends import ObserverSpec

    spec = ObserverSpec.create("learned")
    assert moved[0].key(spec, 0) == jobs[0].key(spec, 0) != jobs[0].key(spec, 1)
    with pytest.raises(ConfigError, match="unknown base"):
        SeverityConfig(base="noon")
    with pytest.raises(ConfigError, match="grid"):
        SeverityConfig(grid=1)


def test_cell_classes() -> None:
    kinds = [Cell(0, 0, 9, h, c).kind for h, c in ((0, 0), (3, 0), (3, 1), (3, 3), (2, 5), (0, 1))]
    assert kinds == [
        "safe with h",
        "correction holds",
        "partly",
        "neither",
        "neither",
        "correction breaks",
    ]
    assert set(kinds) == set(CELL_CLASSES)


def test_a_small_map_runs_resumes_and_draws(tmp_path: Path, contract_file: Path) -> None:
    config = SeverityConfig(
        grid=2,
        tracks=("T1",),
        controllers=("C1",),
        batch_size=4,
        timeout=1.5,
        contract=str(contract_file),
    )
    out = tmp_path / "sev"
    csv_path, fig, timing = run_severity_map(out, config, progress=False)
    rows = read_severity_csv(csv_path)
    assert len(rows) == 4 and {r["fog_density"] for r in rows} == {"0.0", "100.0"}
    # 1.5 s is too short to finish: every run times out safely (the grid starts 55 m behind)
    assert all(r["h_violation"] == "timeout" and r["h_ok"] == "False" for r in rows)
    assert {r["corrected_violation"] for r in rows} == {"timeout"}
    assert timing["batches"] == 2 and timing["batches_run"] == 2
    assert timing["contract_sha256"] == hashlib.sha256(contract_file.read_bytes()).hexdigest()
    assert timing["scene_steps_run"] == 2 * 4 * 30  # 30 steps of 0.05 s per run
    assert fig.stat().st_size > 10_000
    first = csv_path.read_bytes()
    # the same command again: both batches come from their files, the results are the same
    _, _, again = run_severity_map(out, config, progress=False)
    assert again["batches_run"] == 0 and csv_path.read_bytes() == first
    # a torn batch file is recomputed, bit for bit
    (batch,) = (out / "batches" / "corrected").glob("*.json")
    batch.write_text("{")
    _, _, third = run_severity_map(out, config, progress=False)
    assert third["batches_run"] == 1 and csv_path.read_bytes() == first
    s = severity_summary(rows)
    assert s["runs"] == 4 and s["h_fail"] == 4 and s["cells_by_class"]["neither"] == 4
    tables, figures = severity_report_items(out)
    assert tables[0].body[0] == ["runs", "4"] and figures[0].path == out / "severity_map.png"
    assert severity_report_items(tmp_path / "none") == ([], [])
    assert json.loads((out / "timing.json").read_text())["cpus"] >= 1
    assert len(cell_table(rows)) == 4
