"""Measurements of trained policies: how well they fit their demonstrations and how spread their
embeddings are (representation collapse).

- :mod:`dm1.metrics.fit`: MeanFlow residual at a fixed ``(r, t)``, sample error, the demo batch both read.
- :mod:`dm1.metrics.embeddings`: effective rank, spread and PCA of hooked embeddings (collapse).

The programs that apply them to the runs behind ``docs/results.md`` are in the repository's ``studies/``.
"""

from dm1.metrics.embeddings import (
    effective_rank,
    embedding_stats,
    layer_embeddings,
    mean_pairwise_distance,
    pca_2d,
    save_scatter_png,
)
from dm1.metrics.fit import demo_batch, meanflow_residual, sample_error

__all__ = [
    "demo_batch",
    "effective_rank",
    "embedding_stats",
    "layer_embeddings",
    "mean_pairwise_distance",
    "meanflow_residual",
    "pca_2d",
    "sample_error",
    "save_scatter_png",
]
