"""Measurements of trained policies, and the study programs that produced ``docs/results.md``.

Library functions:

- :mod:`dm1.analysis.fit`: MeanFlow residual at a fixed ``(r, t)``, sample error, the demo batch both read.
- :mod:`dm1.analysis.embeddings`: effective rank, spread and PCA of hooked embeddings (collapse).

Programs (``python -m dm1.analysis.<name> --help``, or ``dm1-analysis <name> ...``):
``plain_reference`` (an independent page of plain torch, the yardstick), ``learner_ablation``,
``efficiency_study``, ``dispersion_seeds``, ``success_curve``, ``task_progress``, ``fit_report``,
``collapse``.
"""

from dm1.analysis.embeddings import (
    effective_rank,
    embedding_stats,
    layer_embeddings,
    mean_pairwise_distance,
    pca_2d,
    save_scatter_png,
)
from dm1.analysis.fit import demo_batch, meanflow_residual, sample_error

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
