"""Contract and weights files are read with ``weights_only=True``: a pickle that would run code
is refused and its code never runs. And the shipped contract's coverage, recomputed on pairs
collected afresh, is what its card says and what it was calibrated for.
"""

from __future__ import annotations

import io
import pickle
import zipfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch

from percorr.contracts import (
    conformance,
    load_contract,
    load_contract_card,
    load_default_contract,
    save_contract,
)
from percorr.contracts.conformal import cluster_bootstrap
from percorr.errors import ConfigError
from percorr.experiment.collect import COLLECT_TRACKS, CollectConfig, collect_run, plan_scenes
from percorr.perception.weights import WeightsError, default_weights_path, load_weights
from percorr.rng import make_rng
from percorr.sim.weather import CONTRACT_WEATHERS


class _Payload:
    """Unpickling this object calls ``open(marker, "w")``: it creates the marker file."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[object, tuple[str, str]]:
        return (open, (str(self.marker), "w"))


def _evil_files(tmp_path: Path, marker: Path) -> dict[str, Path]:
    """The payload in three wrappers: a torch zip file of a plain dict (a contract or weights
    lookalike whose tensors entry is the payload), a bare torch file, and a plain pickle."""
    files = {}
    contract_like = {
        "format": "percorr.ppc",
        "schema_version": 2,
        "kind": "bnn",
        "meta": "{}",
        "tensors": {"y_mean": _Payload(marker)},
    }
    weights_like = {"format": "percorr-perception", "version": 1, "state_dict": _Payload(marker)}
    for name, obj in (("contract", contract_like), ("weights", weights_like)):
        buf = io.BytesIO()
        torch.save(obj, buf)
        files[name] = tmp_path / f"{name}.pt"
        files[name].write_bytes(buf.getvalue())
    buf = io.BytesIO()
    torch.save(_Payload(marker), buf)
    files["bare"] = tmp_path / "bare.pt"
    files["bare"].write_bytes(buf.getvalue())
    files["pickle"] = tmp_path / "plain.pkl"
    files["pickle"].write_bytes(
        pickle.dumps({"format": "percorr.ppc", "x": _Payload(marker)}, protocol=2)
    )
    return files


@pytest.fixture
def evil(tmp_path: Path) -> Iterator[tuple[dict[str, Path], Path]]:
    marker = tmp_path / "marker"
    files = _evil_files(tmp_path, marker)
    assert not marker.exists()
    yield files, marker
    assert not marker.exists()


def _unpickle_freely(path: Path) -> None:
    """Unpickle a file with no restriction at all: its pickle stream (a torch file's is the
    ``data.pkl`` inside its zip archive), as a loader without ``weights_only`` would."""
    if zipfile.is_zipfile(path):
        with zipfile.ZipFile(path) as archive:
            stream = next(n for n in archive.namelist() if n.endswith("/data.pkl"))
            data = archive.read(stream)
    else:
        data = path.read_bytes()
    pickle.loads(data)  # the control: the unsafe load the loaders must not do


def test_the_crafted_files_do_run_code_when_unpickled_freely(tmp_path: Path) -> None:
    """The control: unpickled without restriction every crafted file creates the marker, so
    the refusals below are refusals of a real payload."""
    for name in ("contract", "weights", "bare", "pickle"):
        marker = tmp_path / f"marker_{name}"
        _unpickle_freely(_evil_files(tmp_path, marker)[name])
        assert marker.exists(), name


@pytest.mark.parametrize("name", ["contract", "weights", "bare", "pickle"])
def test_load_contract_refuses_a_pickle_that_runs_code(evil, name: str) -> None:
    """Kills: ``weights_only=True`` dropped (or set to ``False``) in ``load_contract``; the
    error not turned into a one-line ``ConfigError``."""
    files, marker = evil
    with pytest.raises(ConfigError, match="not a readable contract file") as info:
        load_contract(files[name])
    assert "\n" not in str(info.value)
    assert not marker.exists()


@pytest.mark.parametrize("name", ["contract", "weights", "bare", "pickle"])
def test_load_weights_refuses_a_pickle_that_runs_code(evil, name: str) -> None:
    """Kills: ``weights_only=True`` dropped (or set to ``False``) in ``load_weights``."""
    files, marker = evil
    with pytest.raises(WeightsError, match="corrupt or unreadable perception weights") as info:
        load_weights(files[name])
    assert "\n" not in str(info.value)
    assert not marker.exists()


@pytest.mark.parametrize("name", ["default", "bnn"])
def test_genuine_files_still_load(tmp_path: Path, name: str) -> None:
    """The refusal is of the payload, not of the format: the shipped weights and a saved copy
    of a shipped contract load (the default reads y and h's ten confidence columns)."""
    net, _ = load_weights(default_weights_path())
    assert not net.training
    est = load_default_contract(name)
    save_contract(est, tmp_path / "copy.pt")
    back = load_contract(tmp_path / "copy.pt")
    row = {"y_d_L": 0.1, "y_d_F": 25.0, "c_lane_points": 40.0, "c_det_conf": 0.8}
    y = np.array([[row.get(n, 0.0) for n in est.y_names]])
    np.testing.assert_array_equal(back.predict_set(y).lower, est.predict_set(y).lower)
    np.testing.assert_array_equal(back.predict_set(y).upper, est.predict_set(y).upper)


# ---------------------------------------------------------------------------------------------
# the shipped contract's coverage, recomputed
# ---------------------------------------------------------------------------------------------
FRESH_SEED = 20_260_101  # not the seed of D (0)
FRESH_PAIRS = 480
FRESH_CONFIG = CollectConfig(duration=2.0)  # [s] short episodes: many of them, little time


@pytest.fixture(scope="module")
def fresh_pairs():
    """Pairs collected afresh with percorr's own collector: every contract weather on every
    track (D's mixture), short episodes, another seed than D's."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        run = collect_run(FRESH_PAIRS, seed=FRESH_SEED, progress=False, config=FRESH_CONFIG)
    finally:
        torch.set_num_threads(before)
    return run


@pytest.mark.parametrize("name", ["default", "bnn"])
def test_shipped_contract_coverage_recomputed_on_fresh_pairs(fresh_pairs, name: str) -> None:
    """The calibrated sets of a shipped contract cover fresh true states at least 90 % of the
    time, as its card says for its held-out part.

    The pairs come from short episodes (as many as the collector plans for them, one per 2 s
    scene) and are correlated within one, so the interval is the cluster bootstrap over
    episodes at 99 %: the card's held-out coverage must lie in it, and it must be narrow enough
    to tell (a contract covering 80 % would fail). ``bnn`` is calibrated over pairs, so 0.9
    must lie in it too (its negative quantile shrinks the raw sets, which cover at least as
    many states); the default is calibrated over episodes (with probability 0.8 an episode has
    0.9 of its pairs covered), so its pairs' coverage must reach 0.9 but may exceed it, and
    its positive quantile widens the raw sets.
    """
    est = load_default_contract(name)
    card = load_contract_card(name)
    part = fresh_pairs.dataset.contract_view(est.y_names).select_state(est.x_names)
    pset = est.predict_set(part.Y)
    rep = conformance(pset, part.X, transform=est.transform)
    raw = conformance(est.predict_set(part.Y, calibrated=False), part.X, transform=est.transform)
    scenes = plan_scenes(CONTRACT_WEATHERS, COLLECT_TRACKS, FRESH_PAIRS, make_rng(0), FRESH_CONFIG)
    assert rep.n == FRESH_PAIRS and fresh_pairs.stats["scenes"] == len(scenes)
    # every episode gives pairs, so the bootstrap below resamples that many clusters
    assert len(np.unique(fresh_pairs.episode)) == len(scenes) >= 40
    lo, hi = cluster_bootstrap(pset.contains(part.X), fresh_pairs.episode, 0.99)
    assert lo <= rep.coverage <= hi and hi - lo < 0.15
    assert lo <= card["heldout"]["coverage"] <= hi, (rep.coverage, lo, hi)
    assert est.confidence_level == 0.9 <= hi, (rep.coverage, lo, hi)
    if name == "bnn":
        assert lo <= 0.9 and est.quantile < 0.0 and rep.k <= raw.k
    else:
        assert est.quantile > 0.0 and rep.k >= raw.k
