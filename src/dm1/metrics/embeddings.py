"""Representation collapse, measured: effective rank, pairwise spread and a PCA scatter of embeddings.

Embeddings are the outputs of named layers of a velocity network (the same hooks as
:class:`~dm1.losses.Dispersion`) on a batch of held-out observations. The network is queried at a
fixed flow time (default ``t = 1``, ``r = 0``: the one-step sampling query) so that only the observation
varies across the batch; pass ``[B]`` times to measure the time embeddings.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import torch
from tensordict import TensorDictBase
from torch import Tensor

from dm1.losses import Dispersion, InfoNCEL2
from dm1.metrics.fit import demo_batch

__all__ = [
    "effective_rank",
    "embedding_stats",
    "layer_embeddings",
    "mean_pairwise_distance",
    "pca_2d",
    "save_scatter_png",
]


def effective_rank(features: Tensor) -> float:
    """``exp(H(p))`` with ``p`` the normalised singular values of the centred ``[B, d]`` features (Roy &
    Vetterli 2007): 1 for a collapsed or rank-1 batch, ``min(B, d)`` for a perfectly isotropic one."""
    flat = features.reshape(features.shape[0], -1).double()
    s = torch.linalg.svdvals(flat - flat.mean(0))
    if s.sum() <= 0:
        return 1.0
    p = s / s.sum()
    p = p[p > 0]
    return float(torch.exp(-(p * p.log()).sum()))


def mean_pairwise_distance(features: Tensor) -> float:
    """Mean Euclidean distance over pairs ``i != j`` of the flattened features."""
    flat = features.reshape(features.shape[0], -1).double()
    dist = torch.cdist(flat, flat)
    b = flat.shape[0]
    return float(dist.sum() / (b * (b - 1)))


def layer_embeddings(
    net,
    observations: TensorDictBase,
    layers: Sequence[str],
    t: float | Tensor = 1.0,
    r: float | Tensor = 0.0,
    seed: int = 0,
) -> dict[str, Tensor]:
    """Detached outputs ``[B, ...]`` of ``layers`` for a batch of observations at flow times ``(r, t)``
    (scalars, or ``[B]`` tensors to spread the time embeddings as in training); ``x_t`` is noise."""
    batch = observations.batch_size[0]
    td = observations.select(*net.obs_keys).copy()
    td.set("x_t", torch.randn((batch, *net.action_shape), generator=torch.Generator().manual_seed(seed)))
    td.set("t", torch.as_tensor(t, dtype=torch.float32).expand(batch))
    td.set("r", torch.as_tensor(r, dtype=torch.float32).expand(batch))
    hooks = Dispersion(net, list(layers), InfoNCEL2(), weight=0.0)  # reuse its hooks; the loss is unused
    was_training = net.training
    try:
        net.eval()
        with torch.enable_grad(), hooks.capture() as features:
            net(td)
    finally:
        net.train(was_training)
        hooks.remove()
    return {name: features[name][0].detach() for name in layers}


def embedding_stats(trained, path, split: str | None = "valid", max_samples: int = 1024):
    """``(stats, cond, episode)`` of a trained policy (:func:`~dm1.train.load_policy`) on the demos
    of ``path`` (``split``; ``None``: all): per layer of :data:`~dm1.nn.EMBEDDING_LAYERS` (and for an image
    policy each camera's ViT feature, ``cond_embed.readout.<camera>``), ``{"effective_rank",
    "mean_pairwise_distance", "dim"}``, with ``cond_embed`` at the one-step query ``(r, t) = (0, 1)`` and
    the time embeddings at ``(r, t)`` drawn as in MeanFlow training (seed 0); ``cond`` ``[B, D]`` the
    condition embeddings and ``episode`` ``[B]`` their demo index (for :func:`pca_2d` scatters)."""
    from dm1.losses import LogitNormal, sample_interval

    net = trained.policy.velocity_net
    batch = demo_batch(trained, path, split, max_samples)
    cameras = [f"cond_embed.readout.{camera}" for camera in trained.spec.cameras]
    features = layer_embeddings(net, batch, ["cond_embed", *cameras])
    r, t = sample_interval(
        LogitNormal(), batch.batch_size[0], 0.5, generator=torch.Generator().manual_seed(0)
    )
    features |= layer_embeddings(net, batch, ["time_embed", "interval_embed"], t=t, r=r)
    stats = {
        layer: {
            "effective_rank": effective_rank(f),
            "mean_pairwise_distance": mean_pairwise_distance(f),
            "dim": int(f[0].numel()),
        }
        for layer, f in features.items()
    }
    return stats, features["cond_embed"], batch["episode"]


def pca_2d(features: Tensor) -> Tensor:
    """``[B, 2]`` projection on the first two principal components of the flattened features."""
    flat = features.reshape(features.shape[0], -1).double()
    centred = flat - flat.mean(0)
    _, _, vh = torch.linalg.svd(centred, full_matrices=False)
    return (centred @ vh[:2].T).float()


def save_scatter_png(
    points: Tensor, labels: Tensor, path: str | Path, size: int = 480, title: str = ""
) -> Path:
    """Scatter ``[N, 2]`` points coloured by integer ``labels`` into a PNG (Pillow; atomic write)."""
    from PIL import Image, ImageDraw

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    image = Image.new("RGB", (size, size), "white")
    draw = ImageDraw.Draw(image)
    margin = 24
    lo, hi = points.min(0).values, points.max(0).values
    span = torch.where(hi - lo > 0, hi - lo, torch.ones_like(hi))
    xy = (points - lo) / span * (size - 2 * margin) + margin
    palette = [
        (31, 119, 180),
        (255, 127, 14),
        (44, 160, 44),
        (214, 39, 40),
        (148, 103, 189),
        (140, 86, 75),
        (227, 119, 194),
        (127, 127, 127),
        (188, 189, 34),
        (23, 190, 207),
    ]
    for (x, y), label in zip(xy.tolist(), labels.tolist(), strict=True):
        colour = palette[int(label) % len(palette)]
        draw.ellipse([x - 2, size - y - 2, x + 2, size - y + 2], fill=colour)
    if title:
        draw.text((margin, 4), title, fill="black")
    tmp = path.with_suffix(".tmp.png")
    image.save(tmp)
    tmp.replace(path)
    return path
