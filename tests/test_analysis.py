"""Collapse measurements on known feature sets."""

from __future__ import annotations

import torch
from tensordict import TensorDict

from dm1.analysis import effective_rank, layer_embeddings, mean_pairwise_distance, pca_2d, save_scatter_png
from dm1.nn import FlowVelocityNet, MLPObsEncoder


def test_effective_rank_and_spread():
    assert effective_rank(torch.ones(32, 8)) == 1.0  # collapsed
    line = torch.randn(32, 1) * torch.ones(1, 8)
    assert abs(effective_rank(line) - 1.0) < 1e-6  # rank one
    iso = torch.linalg.qr(torch.randn(64, 8))[0] * 8
    assert abs(effective_rank(iso) - 8.0) < 0.3
    assert mean_pairwise_distance(torch.ones(5, 3)) == 0.0
    assert abs(mean_pairwise_distance(torch.tensor([[0.0, 0.0], [3.0, 4.0]])) - 5.0) < 1e-9


def test_layer_embeddings_and_png(tmp_path):
    net = FlowVelocityNet((4, 2), MLPObsEncoder(3), width=16, depth=1).train()
    obs = TensorDict({"observation": torch.randn(20, 1, 3)}, [20])
    feats = layer_embeddings(net, obs, ["cond_embed", "time_embed"])
    assert feats["cond_embed"].shape == (20, 64) and not feats["cond_embed"].requires_grad
    assert effective_rank(feats["time_embed"]) == 1.0  # same t for every sample: one point
    assert net.training and not any(m._forward_hooks for m in net.modules())
    points = pca_2d(feats["cond_embed"])
    assert points.shape == (20, 2)
    path = save_scatter_png(points, torch.arange(20) % 3, tmp_path / "img" / "scatter.png", title="t")
    assert path.read_bytes()[:4] == b"\x89PNG"
