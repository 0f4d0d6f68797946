"""Fine-tuning pretrained dm1 policies online with torchrl's PPO (issue 39; ``docs/finetune.md``).

- :mod:`dm1.finetune.exploration`: a flow policy as a stochastic policy with an exact likelihood (the
  stored initial noise, a bounded learnable std on the executed actions): ``ClipPPOLoss``'s actor;
- :mod:`dm1.finetune.decisions`: the env, one chunk per step (torchrl's ``MultiAction``);
- :mod:`dm1.finetune.critic`: the value network;
- :mod:`dm1.finetune.config`, :mod:`dm1.finetune.ppo`, :mod:`dm1.finetune.cli`: the run
  (:class:`FinetuneConfig`, :class:`Finetuner`, :func:`main` for ``recipes/ft_*.py``).
"""

from dm1.finetune.cli import main
from dm1.finetune.config import FinetuneConfig
from dm1.finetune.critic import value_network
from dm1.finetune.decisions import decision_env
from dm1.finetune.exploration import (
    ChunkNoise,
    ChunkNormal,
    ExplorationHead,
    ExploringPolicy,
    collection_policy,
    exploration_actor,
)
from dm1.finetune.ppo import Finetuner, iteration_seed

__all__ = [
    "ChunkNoise",
    "ChunkNormal",
    "ExplorationHead",
    "ExploringPolicy",
    "FinetuneConfig",
    "Finetuner",
    "collection_policy",
    "decision_env",
    "exploration_actor",
    "iteration_seed",
    "main",
    "value_network",
]
