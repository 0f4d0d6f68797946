"""Collapse measurements on known feature sets."""

from __future__ import annotations

import torch
from tensordict import TensorDict

from dm1.metrics import effective_rank, layer_embeddings, mean_pairwise_distance, pca_2d, save_scatter_png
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


def test_embedding_stats_of_an_image_policy_read_its_cameras_and_proprioception(tmp_path):
    """An image policy's collapse statistics are taken on its own observation keys (no object state)
    and cameras, with one entry per camera's ViT feature beside DM1's layers."""
    from dm1.data import RobomimicDataset
    from dm1.metrics import embedding_stats
    from dm1.nn import PolicySpec, VelocityNetConfig, build_policy
    from dm1.train import LoadedPolicy
    from robomimic_fixture import write_robomimic

    path = tmp_path / "image.hdf5"
    write_robomimic(path, lengths=(6, 5), image_keys=["agentview_image"], image_hw=(16, 16))
    keys = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")
    dataset = RobomimicDataset(path, obs_keys=keys, image_keys=["agentview_image"])
    net = VelocityNetConfig(image_embed=16, vit_heads=2, cond_dim=16, width=16, depth=1)
    spec = PolicySpec(
        chunk_len=4, action_dim=7, obs_dim=9, obs_keys=keys, cameras=("agentview",), image_size=16, net=net
    )
    torch.manual_seed(0)
    trained = LoadedPolicy(build_policy(spec), spec, dataset.normalizer, {})
    stats, cond, _ = embedding_stats(trained, path, split=None, max_samples=8)
    assert set(stats) == {"cond_embed", "cond_embed.readout.agentview", "time_embed", "interval_embed"}
    assert stats["cond_embed.readout.agentview"]["dim"] == 128 and cond.shape == (8, 16)
    assert stats["cond_embed.readout.agentview"]["effective_rank"] > 1.0
