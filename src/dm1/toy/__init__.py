"""The 2-D toy and a Can-shaped chunk toy (:mod:`~dm1.toy.mixture`), and ``dm1-toy``
(:mod:`~dm1.toy.demo`): MF + Dispersion, MF and ReFlow on the 2-D mixture at 1 and 128 NFE."""

from dm1.toy.mixture import (
    ChunkMixture,
    ReferencePolicy,
    ToyMixture,
    chunk_precision,
    evaluate_toy,
    mode_coverage,
    sliced_wasserstein,
)

__all__ = [
    "ChunkMixture",
    "ReferencePolicy",
    "ToyMixture",
    "chunk_precision",
    "evaluate_toy",
    "mode_coverage",
    "sliced_wasserstein",
]
