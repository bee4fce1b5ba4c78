"""Network shapes, size, and the folded inference copy."""

from __future__ import annotations

import torch

from percorr.perception.networks import (
    DET_CHANNELS,
    LANE_CLASSES,
    FusedPerceptionNet,
    NetConfig,
    PerceptionNet,
    init_weights,
)


def _net_with_stats() -> PerceptionNet:
    net = PerceptionNet()
    gen = torch.Generator().manual_seed(0)
    init_weights(net, gen)
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                n = m.num_features
                m.running_mean.copy_(torch.rand(n, generator=gen) - 0.5)
                m.running_var.copy_(torch.rand(n, generator=gen) + 0.5)
                m.weight.copy_(torch.rand(n, generator=gen) + 0.5)
                m.bias.copy_(torch.rand(n, generator=gen) - 0.5)
    return net.eval()


def test_shapes_and_size() -> None:
    cfg = NetConfig()
    net = PerceptionNet(cfg).eval()
    x = torch.zeros((2, cfg.height, cfg.width, 3), dtype=torch.uint8)
    with torch.inference_mode():
        det, lane = net(x)
    assert det.shape == (2, DET_CHANNELS, *cfg.grid)
    assert lane.shape == (2, LANE_CLASSES, *cfg.lane_shape)
    n_params = sum(p.numel() for p in net.parameters())
    assert 20_000 < n_params < 200_000  # well under 1 MB of float32 weights


def test_fused_copy_matches() -> None:
    net = _net_with_stats()
    fused = FusedPerceptionNet(net).to(memory_format=torch.channels_last)
    gen = torch.Generator().manual_seed(1)
    x = torch.randint(0, 256, (3, 80, 160, 3), dtype=torch.uint8, generator=gen)
    with torch.inference_mode():
        for a, b in zip(net(x), fused(x), strict=True):
            assert torch.allclose(a, b, atol=1e-4, rtol=1e-4)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fused.modules())


def test_init_is_seeded_and_leaves_global_rng() -> None:
    state = torch.random.get_rng_state()
    a, b = PerceptionNet(), PerceptionNet()
    torch.random.set_rng_state(state)
    init_weights(a, torch.Generator().manual_seed(5))
    init_weights(b, torch.Generator().manual_seed(5))
    assert all(torch.equal(p, q) for p, q in zip(a.parameters(), b.parameters(), strict=True))
    before = torch.random.get_rng_state()
    init_weights(a, torch.Generator().manual_seed(6))
    assert torch.equal(before, torch.random.get_rng_state())
