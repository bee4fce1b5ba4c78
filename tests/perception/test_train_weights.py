"""Training lowers the loss, is seeded, and weights files round-trip with a metadata check."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from percorr.perception.data import DataConfig, generate_dataset
from percorr.perception.learned import LearnedPerception
from percorr.perception.networks import NetConfig, PerceptionNet
from percorr.perception.train import TrainConfig, train_on_dataset
from percorr.perception.weights import FORMAT_VERSION, WeightsError, load_weights, save_weights
from percorr.sim.camera import CameraConfig

CFG = DataConfig(weathers=("TR01", "TR05"), chunk=32)


@pytest.fixture(scope="module")
def tiny() -> tuple[PerceptionNet, list[dict[str, float]]]:
    ds = generate_dataset(CFG, 64, seed=5)
    cfg = TrainConfig(n_train=64, n_val=16, epochs=4, batch_size=16, warmup_steps=2, seed=3)
    return train_on_dataset(ds, ds, cfg)


def test_tiny_training_lowers_the_loss(tiny: tuple[PerceptionNet, list[dict[str, float]]]) -> None:
    _, hist = tiny
    assert len(hist) == 4
    assert hist[-1]["train_total"] < 0.7 * hist[0]["train_total"]
    assert hist[-1]["train_lane"] < hist[0]["train_lane"]
    assert hist[-1]["train_obj"] < hist[0]["train_obj"]
    assert hist[-1]["val_total"] < hist[0]["val_total"]


def test_training_is_seeded() -> None:
    ds = generate_dataset(CFG, 16, seed=9)
    cfg = TrainConfig(n_train=16, n_val=16, epochs=1, batch_size=8, warmup_steps=1, seed=4)
    a, _ = train_on_dataset(ds, None, cfg)
    b, _ = train_on_dataset(ds, None, cfg)
    for (ka, va), (kb, vb) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
        assert ka == kb and torch.equal(va, vb)


def test_weights_round_trip(
    tmp_path: Path, tiny: tuple[PerceptionNet, list[dict[str, float]]]
) -> None:
    net, _ = tiny
    path = save_weights(tmp_path / "w.pt", net, CameraConfig(), {"seed": 3})
    payload = torch.load(path, weights_only=True)
    assert payload["version"] == FORMAT_VERSION and payload["meta"] == {"seed": 3}
    loaded, meta = load_weights(path)
    assert meta == {"seed": 3}
    x = torch.from_numpy(generate_dataset(CFG, 4, seed=1).rgb)
    net.eval()
    with torch.inference_mode():
        for a, b in zip(net(x), loaded(x), strict=True):
            assert torch.equal(a, b)
    h = LearnedPerception.from_weights(path)
    assert h.meta == {"seed": 3}


def test_corrupt_and_mismatched_files(tmp_path: Path) -> None:
    net = PerceptionNet()
    good = save_weights(tmp_path / "good.pt", net, CameraConfig())
    with pytest.raises(WeightsError, match="not found"):
        load_weights(tmp_path / "missing.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"this is not a weights file")
    with pytest.raises(WeightsError, match="corrupt"):
        load_weights(junk)
    cut = tmp_path / "cut.pt"
    cut.write_bytes(good.read_bytes()[:2000])
    with pytest.raises(WeightsError, match="corrupt"):
        load_weights(cut)
    with pytest.raises(WeightsError, match="another camera"):
        load_weights(good, CameraConfig(hfov_deg=50.0))
    with pytest.raises(WeightsError, match="does not match the camera"):
        load_weights(good, CameraConfig(width=192, height=96))
    payload = torch.load(good, weights_only=True)
    payload["version"] = FORMAT_VERSION + 1
    torch.save(payload, tmp_path / "future.pt")
    with pytest.raises(WeightsError, match="version"):
        load_weights(tmp_path / "future.pt")
    payload["version"] = FORMAT_VERSION
    payload["net_config"] = {**payload["net_config"], "c3": 24}
    torch.save(payload, tmp_path / "arch.pt")
    with pytest.raises(WeightsError, match="do not fit"):
        load_weights(tmp_path / "arch.pt")
    torch.save({"hello": 1}, tmp_path / "foreign.pt")
    with pytest.raises(WeightsError, match="not a percorr"):
        load_weights(tmp_path / "foreign.pt")


def test_data_is_reproducible_and_refuses_test_weathers() -> None:
    a = generate_dataset(CFG, 8, seed=2)
    b = generate_dataset(CFG, 8, seed=2)
    c = generate_dataset(CFG, 8, seed=3)
    assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.y_true, b.y_true)
    assert not np.array_equal(a.rgb, c.rgb)
    assert set(np.unique(a.lane_mask)) == {0, 1, 2}
    with pytest.raises(Exception, match="must not be used for perception training"):
        DataConfig(weathers=("TR01", "W6"))
    assert DataConfig(weathers=("W6",), allow_test_weathers=True).weathers == ("W6",)


def test_net_config_validation() -> None:
    with pytest.raises(Exception, match="multiple of 16"):
        NetConfig(height=70)
