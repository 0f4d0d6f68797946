"""Representation collapse, measured: effective rank and spread of hooked embeddings of trained policies.

    python recipes/collapse.py --checkpoints runs/mf_lift/checkpoint.pt runs/mf_disp_lift/checkpoint.pt \\
        --data data/lift_low_dim_200.hdf5 --out docs/img

For each checkpoint (EMA weights) and each hooked layer (``time_embed``, ``interval_embed``, ``cond_embed``) the
embeddings of held-out observations (the ``valid`` split) give the effective rank and the mean pairwise
distance: ``cond_embed`` at the one-step query ``(r, t) = (0, 1)``, the time embeddings at ``(r, t)`` drawn
as in MeanFlow training (they do not depend on the observation); ``<out>/pca_cond_<label>.png`` scatters the
condition embeddings on their first two principal components, coloured by episode. A JSON summary goes
to ``<out>/collapse.json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from dm1.analysis import (
    demo_batch,
    effective_rank,
    layer_embeddings,
    mean_pairwise_distance,
    pca_2d,
    save_scatter_png,
)
from dm1.losses import LogitNormal, sample_interval
from dm1.train import load_trained_policy

LAYERS = ("time_embed", "interval_embed", "cond_embed")


def measure(
    checkpoint: Path, data: Path, split: str, max_samples: int
) -> tuple[dict, torch.Tensor, torch.Tensor]:
    trained = load_trained_policy(checkpoint)
    net = trained.policy.velocity_net
    batch = demo_batch(trained, data, split, max_samples)
    features = layer_embeddings(net, batch, ["cond_embed"])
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


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoints", nargs="+", required=True)
    p.add_argument(
        "--labels", nargs="+", default=None, help="names for the checkpoints (default: folder names)"
    )
    p.add_argument("--data", required=True)
    p.add_argument("--split", default="valid")
    p.add_argument("--max-samples", type=int, default=1024)
    p.add_argument("--out", default="docs/img")
    args = p.parse_args(argv)
    labels = args.labels or [Path(c).parent.name for c in args.checkpoints]
    out = Path(args.out)
    summary = {}
    for label, checkpoint in zip(labels, args.checkpoints, strict=True):
        stats, cond, episodes = measure(Path(checkpoint), Path(args.data), args.split, args.max_samples)
        save_scatter_png(
            pca_2d(cond), episodes, out / f"pca_cond_{label}.png", title=f"{label}: cond_embed PCA"
        )
        summary[label] = stats
        for layer, s in stats.items():
            print(
                f"{label:>16} {layer:>11}: effective rank {s['effective_rank']:6.2f} / {s['dim']:>3}, "
                f"mean pairwise distance {s['mean_pairwise_distance']:.3f}"
            )
    (out / "collapse.json").write_text(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
