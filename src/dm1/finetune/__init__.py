"""Fine-tuning pretrained dm1 policies online with torchrl (issue 39): a flow policy as a stochastic
policy with an exact likelihood (:mod:`dm1.finetune.exploration`), the ``actor_network`` of torchrl's
``ClipPPOLoss``."""

from dm1.finetune.exploration import (
    ChunkNoise,
    ChunkNormal,
    ExplorationHead,
    collection_policy,
    exploration_actor,
)

__all__ = ["ChunkNoise", "ChunkNormal", "ExplorationHead", "collection_policy", "exploration_actor"]
