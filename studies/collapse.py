"""Representation collapse, measured: effective rank and spread of hooked embeddings of trained policies.

    python studies/collapse.py --checkpoints runs/mf_lift/checkpoint.pt runs/mf_disp_lift/checkpoint.pt \\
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

from dm1.metrics import embedding_stats, pca_2d, save_scatter_png
from dm1.train import load_policy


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
        trained = load_policy(checkpoint)
        stats, cond, episodes = embedding_stats(trained, Path(args.data), args.split, args.max_samples)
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
