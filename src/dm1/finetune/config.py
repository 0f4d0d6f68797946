"""What a fine-tuning run is: :class:`FinetuneConfig`, one field per command-line flag."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from dm1.eval.seeds import DEFAULT_EVAL_SEED
from dm1.utils.checks import check_at_least, check_range
from dm1.utils.dataclass_flags import flag_field

__all__ = ["FinetuneConfig"]


@dataclass(frozen=True)
class FinetuneConfig:
    """PPO on a pretrained dm1 policy, one chunk per decision (:mod:`dm1.finetune.ppo`).

    Each iteration collects ``decisions`` decisions (over ``num_envs`` envs, each restarted from scenes
    seeded by the run's ``seed`` and the iteration, so an iteration is a function of the weights it
    starts from: resuming is exact), computes GAE advantages per decision (``gamma``, ``gae_lambda``)
    and runs ``ppo_epochs`` passes of ``ClipPPOLoss`` over minibatches of ``minibatch`` decisions. The
    first ``critic_warmup`` iterations train the critic alone. ``bc_weight`` adds the squared distance
    of the executed chunk's mean to the pretrained policy's (same observation and stored noise), a
    behaviour-cloning anchor; 0 turns it off. ``dispersion_weight`` keeps a dispersive term during the
    PPO updates: the pretrained recipe's regularizer (InfoNCE-L2 if it had none) on the observation
    embedding ``cond_embed``, over each minibatch's observations, at this weight; 0 turns it off. (Only
    ``cond_embed``: a 1-NFE chunk queries one ``(r, t)``, so the time embeddings' rows are all equal.)
    """

    name: str = field(default="ft", metadata={"flag": None})
    init: str = flag_field("", "the pretrained policy: a checkpoint or zoo/<name>.pt")
    iterations: int = flag_field(100, "PPO iterations (collection + update)")
    decisions: int = flag_field(400, "decisions (chunks) collected per iteration, over all envs")
    num_envs: int = flag_field(2, "envs, each in its own worker process")
    ppo_epochs: int = flag_field(4, "passes over each iteration's decisions")
    minibatch: int = flag_field(200, "decisions per gradient step")
    actor_lr: float = flag_field(1e-5, "AdamW learning rate of the policy's network")
    std_lr: float = flag_field(1e-3, "learning rate of the exploration std")
    critic_lr: float = flag_field(1e-3, "learning rate of the critic")
    clip_epsilon: float = flag_field(0.1, "PPO's ratio clip")
    gamma: float = flag_field(0.99, "discount per decision")
    gae_lambda: float = flag_field(0.95, "GAE's lambda")
    init_std: float = flag_field(0.05, "exploration std at the start (normalised action units)")
    min_std: float = flag_field(0.01, "smallest exploration std")
    max_std: float = flag_field(0.2, "largest exploration std")
    bc_weight: float = flag_field(0.0, "weight of the squared distance to the pretrained chunk")
    dispersion_weight: float = flag_field(
        0.0, "weight of the dispersive term on cond_embed during PPO (0: off)"
    )
    critic_warmup: int = flag_field(2, "first iterations that train the critic only")
    freeze_encoder: bool = flag_field(False, "keep the observation encoder (cond_embed) fixed")
    max_grad_norm: float = flag_field(1.0, "gradient-norm clip of each step")
    seed: int = flag_field(0, "seed of the scenes, the exploration noise and the minibatches")
    keep_every: int | None = flag_field(None, "keep a policy snapshot every N iterations")
    eval_episodes: int = flag_field(50, "episodes of the final evaluation at 1 NFE (0: none)")
    eval_seed: int = flag_field(DEFAULT_EVAL_SEED, "seed of the final evaluation")
    mcap_episodes: int = flag_field(
        2,
        "episodes logged as MCAP: of the final evaluation (<out>/mcap/), of the exploring policy at each kept snapshot",
    )
    max_episode_steps: int | None = flag_field(None, "episode limit in control steps", shown="the task's")

    def __post_init__(self) -> None:
        check_at_least(self, ("iterations", "decisions", "num_envs", "ppo_epochs", "minibatch", "keep_every"))
        check_at_least(self, ("critic_warmup", "eval_episodes", "eval_seed", "seed", "mcap_episodes"), 0)
        if self.decisions % self.num_envs:
            raise ValueError(f"decisions ({self.decisions}) must be a multiple of num_envs ({self.num_envs})")
        if not 0 < self.min_std < self.init_std < self.max_std:
            raise ValueError(
                "exploration std needs 0 < min_std < init_std < max_std, got "
                f"{self.min_std}, {self.init_std}, {self.max_std}"
            )
        for key in ("gamma", "gae_lambda"):
            check_range(key, getattr(self, key), low=0, high=1)
        for key in ("actor_lr", "std_lr", "critic_lr", "clip_epsilon", "max_grad_norm"):
            check_range(key, getattr(self, key), low=0, low_inclusive=False)
        check_range("bc_weight", self.bc_weight, low=0)
        check_range("dispersion_weight", self.dispersion_weight, low=0)
        if self.dispersion_weight and self.freeze_encoder:
            raise ValueError(
                "dispersion_weight spreads cond_embed's outputs, which freeze_encoder keeps fixed: give one"
            )

    def to_dict(self) -> dict:
        return asdict(self)
