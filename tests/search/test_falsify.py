"""Falsification: the search space, the samplers behind one interface, the search loop, its
outputs, and failures that `percorr evaluate` replays bit for bit."""

from __future__ import annotations

import json
import random
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest

from percorr.cli import run_app
from percorr.errors import ConfigError
from percorr.rng import make_rng
from percorr.search.backends import (
    BatchJob,
    BatchResult,
    LocalBackend,
    ObserverSpec,
    run_batch,
)
from percorr.search.falsify import (
    MAX_CURVATURE,
    Dim,
    FalsifyConfig,
    UniformSampler,
    VerifaiSampler,
    distinct_flags,
    falsify,
    load_search_space,
    search_space_from_dict,
)
from percorr.sim.track import load_track_toml
from percorr.sim.world import World


class CountingBackend(LocalBackend):
    """The local backend, counting the jobs it ran."""

    def __init__(self) -> None:
        super().__init__()
        self.ran: list[int] = []

    def run(
        self, jobs: Sequence[BatchJob], observer: ObserverSpec, seed: int
    ) -> Iterator[BatchResult]:
        for job in jobs:
            self.ran.append(job.index)
            yield run_batch(job, observer, seed)


# A small space where h alone fails often: dense fog, short runs.
TEST_SPACE: dict[str, Any] = {
    "name": "test",
    "run": {"timeout": 3.0},
    "weather": {"fog_density": [60.0, 95.0], "precipitation": [50.0, 100.0]},
    "lead": {"speed": [12.0, 16.0]},
    "start": {"gap": [25.0, 40.0], "ego_offset": [-0.5, 0.5]},
    "track": {"choices": ["T1", "generated"], "generated": {"arcs": 1}},
    "controller": {"choices": ["C1", "C3"]},
}


def _space(**changes: Any) -> Any:
    data = {**TEST_SPACE, **changes}
    return search_space_from_dict(data, "test.toml")


def test_the_example_space_stays_inside_what_the_guarantee_assumes(tmp_path: Path) -> None:
    from percorr.runtime.invariant import load_invariant_set

    space = load_search_space()
    assert space.dimension == 19 and space.names[:2] == (
        "weather.fog_density",
        "weather.fog_distance",
    )
    dims = {d.name: d for d in space.dims}
    assert dims["weather.fog_density"].high <= 95.0  # the contract weathers' span E'
    assert dims["lead.decel"].high <= 8.0 and space.fixed["lead.accel"] <= 3.5
    assert max(abs(dims["track.curvature_1"].low), dims["track.curvature_1"].high) <= MAX_CURVATURE
    assert space.fixed["run.set_speed"] == 20.0
    points = make_rng(0).random((40, space.dimension))
    scenarios = [space.scenario(u, f"c{i}", i, tmp_path)[0] for i, u in enumerate(points)]
    world = World(scenarios)
    assert load_invariant_set().contains(world.reset(0)).all()  # every start lies in R
    assert all(max(s.max_abs_curvature for s in t.segments) <= MAX_CURVATURE for t in world.tracks)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"wind": {}}, "unknown table"),
        ({"lead": {"decel": [2.0, 12.0]}}, "decel"),
        ({"weather": {"fog_density": [5.0, 1.0]}}, "low < high"),
        ({"weather": {"fog": 3.0}}, "unknown key"),
        (
            {"track": {"choices": ["T1", "generated"], "generated": {"curvature": [-0.01, 0.01]}}},
            "1/150",
        ),
        ({"samplers": {"ce": {"temperature": 1.0}}}, "unknown key"),
        ({"samplers": {"ga": {}}}, "known"),
        ({"controller": {"choices": []}}, "non-empty"),
        ({"track": {"choices": ["T9", "T1"]}}, "unknown track"),
    ],
)
def test_bad_spaces_fail_with_one_clear_error(change: dict[str, Any], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        _space(**change)


def test_nothing_to_search_and_bad_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="nothing to search"):
        search_space_from_dict({"name": "x"}, "x.toml")
    with pytest.raises(ConfigError, match="cannot read"):
        load_search_space(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = ", "utf-8")
    with pytest.raises(ConfigError, match="malformed"):
        load_search_space(bad)


def test_choices_ranges_and_distance_coordinates(tmp_path: Path) -> None:
    d = Dim("track", choices=("T1", "T2", "T3"))
    assert [d.value(u) for u in (0.0, 0.34, 0.999, 1.0)] == ["T1", "T2", "T3", "T3"]
    assert d.centre(0.34) == pytest.approx(0.5) and Dim("x", 2.0, 4.0).value(0.25) == 2.5
    space = _space()
    names = space.names
    u = np.full(space.dimension, 0.25)  # track T1: the generated track's coordinates are inert
    coords = space.distance_coords(u)
    k, g = names.index("track"), names.index("track.curvature_1")
    assert coords[k] == 0.25 and coords[g] == 0.5
    u[k] = 0.75  # generated
    sc, params = space.scenario(u, "gen", 5, tmp_path)
    assert params["track"] == "generated" and space.distance_coords(u)[g] == 0.25
    track = load_track_toml(sc.track)
    assert track.segments[0].kind == "straight"
    assert max(s.max_abs_curvature for s in track.segments) <= MAX_CURVATURE
    assert track.segments[2].curvature_start == pytest.approx(-MAX_CURVATURE / 2)
    assert sc.weather.endswith("weathers/gen.toml") and sc.seed == 5 and sc.timeout == 3.0


def test_distinct_failures_are_separated_by_delta() -> None:
    pts = np.array([[0.0, 0.0], [0.05, 0.05], [0.5, 0.5], [0.0, 0.2], [0.9, 0.9]])
    failed = np.array([True, True, True, True, False])
    # RMS distance of [0.05, 0.05] to the first is 0.05 < 0.1; [0, 0.2] is 0.141 away
    assert distinct_flags(pts, failed, 0.1).tolist() == [True, False, True, True, False]
    assert distinct_flags(pts, failed, 0.0).tolist() == [True, True, True, True, False]


def test_uniform_sampler_is_seeded() -> None:
    a, b = UniformSampler(3, make_rng(4)), UniformSampler(3, make_rng(4))
    assert np.array_equal(a.ask(5), b.ask(5)) and a.ask(2).shape == (2, 3)


def _toy_rho(u: np.ndarray) -> np.ndarray:
    """Failures (rho <= 0) in a small corner of the cube."""
    return np.sqrt(np.mean((u - 0.9) ** 2, axis=1)) - 0.15


@pytest.mark.parametrize("kind", ["ce", "sa", "mab"])
def test_verifai_samplers_are_seeded_and_keep_to_their_own_generators(kind: str) -> None:
    pytest.importorskip("verifai")
    params = {
        "ce": {"alpha": 0.9, "thres": 0.3, "buckets": 5},
        "mab": {"alpha": 0.9, "thres": 0.3, "buckets": 5},
        "sa": {"T": 0.5, "decay_rate": 0.9, "iterations": 20},
    }[kind]
    np.random.seed(123)  # noqa: NPY002  (the legacy global state must be left as it was)
    random.seed(7)
    before_np, before_py = np.random.get_state()[1].copy(), random.getstate()  # noqa: NPY002
    runs = []
    for _ in range(2):
        s = VerifaiSampler(kind, 4, seed=11, params=params)
        pts = []
        for _ in range(5):
            u = s.ask(6)
            s.tell(_toy_rho(u))
            pts.append(u)
        runs.append(np.concatenate(pts))
    assert np.array_equal(runs[0], runs[1]) and runs[0].shape == (30, 4)
    assert np.all((runs[0] >= 0.0) & (runs[0] <= 1.0))
    assert np.array_equal(np.random.get_state()[1], before_np) and random.getstate() == before_py  # noqa: NPY002
    with pytest.raises(ValueError, match="robustness values"):
        s.ask(2)
        s.tell(np.zeros(3))


def test_simulated_annealing_proposes_around_its_current_point() -> None:
    """VerifAI 2.2.0 would draw every point uniformly; the adapter makes it anneal."""
    pytest.importorskip("verifai")
    s = VerifaiSampler("sa", 6, seed=3, params={"T": 0.5, "decay_rate": 0.5, "iterations": 20})
    s.tell(_toy_rho(s.ask(4)))
    inner = s._inner()
    assert not inner.is_first_sample
    width = 0.5**inner.num_iter_in_epoch
    centre = np.asarray(inner.old_sample)
    u = s.ask(8)
    assert width < 0.2 and np.all(np.abs(u - centre) <= width / 2 + 1e-12)


def test_cross_entropy_finds_more_of_a_small_failure_region_than_uniform() -> None:
    pytest.importorskip("verifai")
    ce = VerifaiSampler("ce", 4, seed=0, params={"alpha": 0.9, "thres": 0.2, "buckets": 5})
    uni = UniformSampler(4, make_rng(0))
    found = {}
    for s in (ce, uni):
        n = 0
        for _ in range(30):
            u = s.ask(10)
            rho = _toy_rho(u)
            s.tell(rho)
            n += int((rho <= 0).sum())
        found[s.name] = n
    assert found["ce"] >= 3 * max(found["random"], 1), found


def test_bayesian_optimisation_batches_are_not_copies_of_one_point() -> None:
    pytest.importorskip("verifai")
    try:
        import GPyOpt  # noqa: F401
    except Exception:
        pytest.skip("GPyOpt is not installed (the falsify-bo extra)")
    s = VerifaiSampler("bo", 3, seed=1, params={"init_num": 4})
    s.tell(_toy_rho(s.ask(4)))
    u = s.ask(3)
    gaps = [np.abs(u[i] - u[j]).max() for i in range(3) for j in range(i)]
    assert min(gaps) > 1e-3, u
    s.tell(_toy_rho(u))
    inner = s._inner()
    assert inner.X.shape == (7, 3) and np.allclose(inner.Y[:, 0], _toy_rho(inner.X))


def _run(space: Any, out: Path, backend: Any, samplers: tuple[str, ...] = ("random", "ce")) -> Any:
    config = FalsifyConfig(samplers=samplers, budget=3, batch=2, seed=0)
    return falsify(space, config, ObserverSpec.create("learned"), backend, out)


def test_falsify_writes_its_outputs_and_the_failures_replay_bit_for_bit(tmp_path: Path) -> None:
    pytest.importorskip("verifai")
    out = tmp_path / "run"
    first = CountingBackend()
    run = _run(_space(), out, first)
    assert first.ran == [0, 1, 2, 3]  # two rounds (2 + 1 candidates) of two samplers
    table = pq.read_table(out / "evaluations.parquet").to_pydict()
    assert len(table["scenario"]) == 6 and table["sampler"][:3] == ["random"] * 3
    rho = np.array(table["robustness"])
    assert np.array_equal(np.array(table["failure"]), rho <= 0.0)
    assert all(0.0 <= x <= 1.0 for x in table["u.weather.fog_density"])
    summary = json.loads((out / "summary.json").read_text("utf-8"))
    by = {s["sampler"]: s for s in summary["samplers"]}
    assert by["random"]["failures"] == int(np.sum(rho[:3] <= 0))
    assert by["random"]["distinct_failures"] <= by["random"]["failures"]
    assert (out / "failures_vs_simulations.png").stat().st_size > 10_000
    assert "| random | 3 |" in (out / "comparison.md").read_text("utf-8")
    rep = run.replay
    # A scene's run does not depend on its batch: every failure of the search fails again in
    # the replay, with the search's robustness to the bit.
    assert rep["found"] == int(np.sum(rho <= 0)) >= 1
    assert rep["confirmed"] == rep["exact"] == rep["found"]
    assert (out / "failures.toml").exists()
    assert rep["command"].split()[2:4] == ["--observer", "learned"]
    # the same command again resumes: nothing is simulated, the outputs are the same
    csv_before = (out / "evaluations.csv").read_bytes()
    second = CountingBackend()
    _run(_space(), out, second)
    assert second.ran == [] and (out / "evaluations.csv").read_bytes() == csv_before


def test_replayed_failures_rerun_byte_for_byte_with_the_printed_command(tmp_path: Path) -> None:
    from percorr.experiment.grid import grid_scenario
    from percorr.search.falsify import replay_failures

    # h leaves the lane within seconds in W1 and W2, in any batch: both replay as failures.
    failures = [grid_scenario("T1", "W1", "C1"), grid_scenario("T3", "W2", "C2")]
    rep = replay_failures(failures, ObserverSpec.create("learned"), 0, tmp_path)
    assert rep["found"] == rep["confirmed"] == 2
    cmd = rep["command"].split()[2:]
    assert cmd[:2] == ["--observer", "learned"]
    assert run_app(["evaluate", *cmd, "--out", str(tmp_path / "again")]) == 0
    replayed = (tmp_path / "again" / "results.csv").read_bytes()
    assert replayed == (tmp_path / "replay" / "results.csv").read_bytes()
    assert replayed.count(b"lane_departure") + replayed.count(b"collision") == 2


def test_falsify_with_a_pluggable_corrector(tmp_path: Path) -> None:
    """Any observer factory (here h corrected by an exact contract) is a falsification target."""
    from percorr.contracts import BoundedErrorContract
    from percorr.experiment.corrected import CorrectedObserver
    from percorr.perception import LearnedObserver, load_perception
    from percorr.runtime.corrector import RuntimeCorrector
    from percorr.runtime.invariant import load_invariant_set
    from percorr.runtime.risk import RiskFunction

    def build() -> Any:
        ppc = BoundedErrorContract(
            ("theta", "d_L", "d_F"),
            (0, 1, 2),
            (-0.03, -0.3, -1.5),
            (0.03, 0.3, 1.5),
            n_samples=20,
            rng=make_rng(0),
        )
        corrector = RuntimeCorrector(ppc, load_invariant_set(), RiskFunction.paper())
        return CorrectedObserver(LearnedObserver(load_perception()), corrector, name="exact")

    spec = ObserverSpec("exact", factory=build)
    config = FalsifyConfig(samplers=("random",), budget=2, batch=2)
    run = falsify(_space(), config, spec, LocalBackend(), tmp_path)
    assert len(run.records) == 2 and run.summaries[0].simulations == 2
    assert spec.identity()["factory"].endswith("build")


def test_falsify_cli_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    space = tmp_path / "s.toml"
    space.write_text('name = "s"\n[weather]\nfog_density = [0.0, 10.0]\n', "utf-8")
    base = ["falsify", "--space", str(space), "--out", str(tmp_path / "o"), "--budget", "1"]
    for argv in (
        [*base, "--samplers", "random,genetic"],
        [*base, "--observer", "learned", "--contract", "default"],
        [*base, "--batch", "0"],
        ["falsify", "--space", str(tmp_path / "none.toml")],
    ):
        assert run_app(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: "), (argv, err)
