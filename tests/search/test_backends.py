"""Execution backends: same results on every backend and split, resumable sweeps, jobs that
carry their files."""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator, Sequence
from pathlib import Path

import pytest

from percorr.cli import run_app
from percorr.errors import ConfigError
from percorr.experiment.evaluate import evaluate_batch, read_results_csv
from percorr.experiment.grid import scenario_grid
from percorr.experiment.scenario_files import weather_toml
from percorr.search.backends import (
    BatchJob,
    BatchResult,
    LocalBackend,
    ObserverSpec,
    _materialise_contract,
    make_backend,
    run_batch,
    run_sweep,
    split_batches,
    sweep_rows,
)
from percorr.sim.scenario import Scenario
from percorr.sim.weather import get_weather
from percorr.util.files import write_text_atomic

PERFECT = ObserverSpec.create("perfect")


def _grid(timeout: float = 6.0) -> list[Scenario]:
    return [s.with_(timeout=timeout) for s in scenario_grid()]


class CountingBackend(LocalBackend):
    """The local backend, counting the jobs it ran and stopping (Ctrl-C) after ``stop_after``."""

    def __init__(self, stop_after: int | None = None) -> None:
        super().__init__()
        self.ran: list[int] = []
        self.stop_after = stop_after

    def run(
        self, jobs: Sequence[BatchJob], observer: ObserverSpec, seed: int
    ) -> Iterator[BatchResult]:
        for job in jobs:
            if self.stop_after is not None and len(self.ran) == self.stop_after:
                raise KeyboardInterrupt
            self.ran.append(job.index)
            yield run_batch(job, observer, seed)


def test_split_batches_in_order() -> None:
    grid = _grid()
    jobs = split_batches(grid, 20)
    assert [len(j.scenarios) for j in jobs] == [20, 20, 14] and [j.index for j in jobs] == [0, 1, 2]
    assert [s.name for j in jobs for s in j.scenarios] == [s.name for s in grid]
    assert len(split_batches(grid)) == 1
    with pytest.raises(ConfigError, match="batch size"):
        split_batches(grid, -1)
    with pytest.raises(ConfigError, match="no scenarios"):
        split_batches([], 3)


def test_a_one_batch_sweep_is_the_plain_evaluation() -> None:
    scenarios = _grid()[:6]
    (res,) = run_sweep(split_batches(scenarios), PERFECT, 3, LocalBackend())
    plain = evaluate_batch(scenarios, PERFECT.build(), seed=3, progress=False)
    assert json.dumps([r.__dict__ for r in res.rows]) == json.dumps([r.__dict__ for r in plain])
    assert len(res.margins) == 6 and all(m.robustness > 0 for m in res.margins)


def test_job_keys_follow_content_not_paths(tmp_path: Path) -> None:
    w = write_text_atomic(tmp_path / "a" / "fog.toml", weather_toml(get_weather("W3")))
    sc = Scenario("one", weather=str(w), timeout=3.0)
    job = BatchJob.of(0, [sc])
    assert job.files == ((str(w), w.read_text("utf-8")),)
    key = job.key(PERFECT, 0)
    moved = write_text_atomic(tmp_path / "b" / "fog.toml", w.read_text("utf-8"))
    assert BatchJob.of(0, [sc.with_(weather=str(moved))]).key(PERFECT, 0) == key
    assert job.key(PERFECT, 1) != key
    assert job.key(ObserverSpec.create("learned"), 0) != key
    write_text_atomic(moved, weather_toml(get_weather("W2").replace(name="W3")))
    assert BatchJob.of(0, [sc.with_(weather=str(moved))]).key(PERFECT, 0) != key
    with pytest.raises(ConfigError, match="cannot read"):
        BatchJob.of(0, [sc.with_(weather=str(tmp_path / "gone.toml"))])
    with pytest.raises(ConfigError, match="unique"):
        BatchJob(0, (sc, sc))


def test_a_job_runs_where_its_files_are_not(tmp_path: Path) -> None:
    """A worker on another machine: the weather file exists only inside the job."""
    w = write_text_atomic(tmp_path / "fog.toml", weather_toml(get_weather("W5").replace(name="x")))
    job = BatchJob.of(0, [Scenario("a", weather=str(w), timeout=3.0), Scenario("b", timeout=3.0)])
    here = run_batch(job, PERFECT, 0)
    w.unlink()
    elsewhere = run_batch(job, PERFECT, 0)
    assert elsewhere.fingerprint() == here.fingerprint()
    assert elsewhere.rows[0].weather == str(w)  # rows name the original file


def test_an_interrupted_sweep_resumes_and_loses_nothing(tmp_path: Path) -> None:
    jobs = split_batches(_grid(), 9)
    ck = tmp_path / "batches"
    reference = run_sweep(jobs, PERFECT, 0, LocalBackend())
    first = CountingBackend(stop_after=2)
    with pytest.raises(KeyboardInterrupt):
        run_sweep(jobs, PERFECT, 0, first, ck)
    assert first.ran == [0, 1] and len(list(ck.glob("*.json"))) == 2
    # a torn checkpoint (a crash mid-write elsewhere) is recomputed, not trusted
    torn = ck / f"{jobs[1].key(PERFECT, 0)}.json"
    torn.write_text(torn.read_text("utf-8")[:100], "utf-8")
    second = CountingBackend()
    resumed: list[int] = []
    results = run_sweep(
        jobs,
        PERFECT,
        0,
        second,
        ck,
        on_result=lambda r, old: resumed.append(r.index) if old else None,
    )
    assert resumed == [0] and second.ran == [1, 2, 3, 4, 5]
    assert [r.fingerprint() for r in results] == [r.fingerprint() for r in reference]
    third = CountingBackend()
    run_sweep(jobs, PERFECT, 0, third, ck)
    assert third.ran == []
    assert not [p for p in ck.iterdir() if p.name.startswith(".")]  # no temporary files left
    # another seed is another sweep: nothing is reused
    fourth = CountingBackend()
    run_sweep(jobs[:1], PERFECT, 1, fourth, ck)
    assert fourth.ran == [0]


def test_observer_specs(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="unknown observer"):
        ObserverSpec.create("oracle")
    with pytest.raises(ConfigError, match="only to the corrected"):
        ObserverSpec.create("learned", "default")
    with pytest.raises(ConfigError):
        ObserverSpec.create("corrected", str(tmp_path / "missing.pt"))
    assert ObserverSpec.create("learned").identity() == {
        "observer": "learned",
        "contract": None,
        "factory": None,
    }
    # contract bytes travel with the spec and are written where the original is missing
    src = tmp_path / "c.pt"
    src.write_bytes(b"contract bytes")
    assert _materialise_contract(str(src), src.read_bytes()) == src
    src.unlink()
    copy = _materialise_contract(str(src), b"contract bytes")
    assert copy != src and copy.read_bytes() == b"contract bytes"
    with pytest.raises(ConfigError, match="unknown backend"):
        make_backend("slurm")


def test_corrector_choices_keep_the_default_identity() -> None:
    """Checkpoints of existing runs still resume: the default spec hashes as it always did."""
    default = ObserverSpec.create("corrected")
    assert default == ObserverSpec.create("corrected", None, "paper", False)
    assert default.identity() == {"observer": "corrected", "contract": None, "factory": None}
    value = ObserverSpec.create("corrected", corrector="value")
    monitored = ObserverSpec.create("corrected", monitor=True)
    assert value.identity() == {**default.identity(), "corrector": "value", "monitor": False}
    job = BatchJob.of(0, _grid(3.0)[:2])
    keys = {job.key(s, 0) for s in (default, value, monitored)}
    assert len(keys) == 3
    with pytest.raises(ConfigError, match="unknown corrector"):
        ObserverSpec.create("corrected", corrector="best")
    with pytest.raises(ConfigError, match="only to the corrected"):
        ObserverSpec.create("learned", monitor=True)
    with pytest.raises(ConfigError, match="factory"):
        ObserverSpec("x", factory=PERFECT.build, corrector="robust")


def test_a_sweep_with_another_corrector_runs_its_own_loop() -> None:
    """A one-batch sweep of the value corrector behind the monitor is the plain evaluation of
    the same loop (its fallback controller included), labelled as evaluate-correctors does."""
    from percorr.experiment.observers import make_loop

    scenarios = [s.with_(timeout=3.0) for s in scenario_grid()[12:14]]
    spec = ObserverSpec.create("corrected", corrector="value", monitor=True)
    (res,) = run_sweep(split_batches(scenarios), spec, 0, LocalBackend())
    loop = make_loop("corrected", None, "value", True)
    plain = evaluate_batch(
        scenarios, loop.observer, seed=0, progress=False, make_controller=loop.make_controller
    )
    assert json.dumps([r.__dict__ for r in res.rows]) == json.dumps([r.__dict__ for r in plain])
    assert {r.observer for r in res.rows} == {"corrected-value-monitor"}


def test_evaluate_cli_sweeps_batches_and_resumes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    names = "T1-W3-C1,T2-W6-C2,T3-W1-C3,T1-W6-C2,T2-W2-C1"
    assert run_app(["evaluate", "--scenarios", names, "--out", str(tmp_path / "plain")]) == 0
    args = ["evaluate", "--scenarios", names, "--batch-size", "2", "--out", str(tmp_path / "b")]
    assert run_app(args) == 0
    plain = read_results_csv(tmp_path / "plain" / "results.csv")
    assert read_results_csv(tmp_path / "b" / "results.csv") == plain  # h* sees no noise
    assert len(list((tmp_path / "b" / "batches").glob("*.json"))) == 3
    shutil.rmtree(tmp_path / "plain")
    assert run_app(args) == 0  # resumes from the three checkpoints
    assert read_results_csv(tmp_path / "b" / "results.csv") == plain
    capsys.readouterr()
    for argv in (
        [*args[:-2], "--batch-size", "-1", "--out", str(tmp_path / "x")],
        [*args, "--backend", "slurm"],
    ):
        assert run_app(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: "), (argv, err)


def test_sweep_rows_in_job_order() -> None:
    jobs = split_batches(_grid(3.0)[:5], 2)
    rows = sweep_rows(run_sweep(jobs, PERFECT, 0, LocalBackend()))
    assert [r.scenario for r in rows] == [s.name for j in jobs for s in j.scenarios]


def test_local_and_ray_agree_bit_for_bit(tmp_path: Path) -> None:
    """A local Ray of 2 CPUs: the 54-scenario sweep with h*, a sweep with h (torch in the
    workers) whose scenarios name a weather file, in batches finished in any order."""
    pytest.importorskip("ray")
    from percorr.search.backends import RayBackend

    grid = jobs54 = split_batches(_grid(90.0), 9)
    w = write_text_atomic(tmp_path / "rain.toml", weather_toml(get_weather("W4").replace(name="r")))
    small = [s.with_(timeout=3.0) for s in scenario_grid()[:5]]
    small[2] = small[2].with_(weather=str(w))
    jobs_h = split_batches(small, 2)
    learned = ObserverSpec.create("learned")
    local54 = run_sweep(jobs54, PERFECT, 0, LocalBackend())
    local_h = run_sweep(jobs_h, learned, 1, LocalBackend())
    ray = RayBackend(num_cpus=2)
    try:
        assert ray.cpus == 2
        ray54 = run_sweep(grid, PERFECT, 0, ray, tmp_path / "ck")
        ray_h = run_sweep(jobs_h, learned, 1, ray)
    finally:
        ray.close()
    assert [r.fingerprint() for r in ray54] == [r.fingerprint() for r in local54]
    assert [r.fingerprint() for r in ray_h] == [r.fingerprint() for r in local_h]
    assert sum(len(r.rows) for r in ray54) == 54 and len(list((tmp_path / "ck").iterdir())) == 6
    assert all(r.safe and r.finished for r in sweep_rows(ray54))
