"""PPO fine-tuning of a pretrained dm1 policy with torchrl: :class:`Finetuner`.

Per iteration ``k`` (:class:`~dm1.finetune.config.FinetuneConfig` names every knob):

1. the collector's envs restart from scenes seeded by ``(seed, k)`` (:func:`iteration_seed`, below the
   evaluation seeds), the initial-noise generator and torch's global generator (which torchrl's actor
   samples the exploration from) from the same pair, and torchrl's ``Collector``
   gathers ``decisions`` chunks with the stochastic actor (:func:`~dm1.finetune.collection_policy`);
2. torchrl's ``GAE`` writes advantages and value targets per decision;
3. ``ppo_epochs`` passes of torchrl's ``ClipPPOLoss`` (plus ``bc_weight`` times the squared distance of
   the chunk's mean to the pretrained policy's, and ``dispersion_weight`` times a dispersive term on the
   observation embedding of the same forward pass, :func:`fine_tuning_dispersion`) over shuffled
   minibatches (shuffled by ``(seed, k)``);
4. the run folder gets ``finetune.pt`` (everything to resume, written atomically), ``policy.pt`` (the
   fine-tuned policy, a checkpoint ``dm1-eval``, ``dm1-export`` and ``dm1-zoo`` take like any other, at
   the pretrained NFE) and a row of ``train_log.csv`` (and TensorBoard): success rate and return of the
   episodes that ended in the batch, exploration std, KL to the pretrained policy, value loss,
   explained variance, clip fraction, decisions, environment steps and CPU minutes; at each kept
   snapshot (``keep_every``) also MCAP logs of ``mcap_episodes`` episodes of the exploring policy as it
   is then (``mcap/iteration_<k>/``, :class:`~dm1.finetune.exploration.ExploringPolicy`, 1 env, its
   own scenes and generator, so the run's exactness is untouched).

Because an iteration depends only on the weights it starts from and ``(seed, k)``, ``--resume`` from
``finetune.pt`` continues exactly: episodes do not run across iterations (each iteration's envs restart),
at the cost of the episodes cut at an iteration's end (bootstrapped by the critic, not lost from GAE).
"""

from __future__ import annotations

import contextlib
import copy
import math
import time
from dataclasses import fields, replace
from pathlib import Path

import torch
from tensordict import TensorDictBase
from torch import distributions
from torchrl.collectors import Collector
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from dm1.eval.seeds import EVAL_SEED_OFFSET
from dm1.finetune.config import FinetuneConfig
from dm1.finetune.critic import value_network
from dm1.finetune.decisions import decision_env
from dm1.finetune.exploration import ExploringPolicy, collection_policy, exploration_actor
from dm1.losses import REGULARIZERS, Dispersion
from dm1.train.checkpoint import (
    CheckpointError,
    check_optimizer_state,
    check_weights,
    load_checkpoint,
    save_checkpoint,
)
from dm1.train.inference_checkpoint import POLICY_ENTRIES, load_policy, recipe_fields_now
from dm1.train.logs import CSVLog, TensorBoardLog, tensorboard_available
from dm1.train.trainer import NonFiniteLossError
from dm1.utils.checks import check_range

__all__ = ["CHECKPOINT_NAME", "POLICY_NAME", "Finetuner", "fine_tuning_dispersion", "iteration_seed"]

CHECKPOINT_NAME = "finetune.pt"
POLICY_NAME = "policy.pt"
SNAPSHOT_DIR = "snapshots"
#: env seeds reserved per iteration (the most envs a run may use)
_SEEDS_PER_ITERATION = 16
#: config fields a resumed run may change (how long it runs and how it is evaluated at the end)
_RESUMABLE_CHANGES = ("iterations", "eval_episodes", "eval_seed", "mcap_episodes", "keep_every")


def iteration_seed(seed: int, iteration: int) -> int:
    """The seed of env 0 in iteration ``iteration`` of a run seeded ``seed`` (env ``i`` gets this plus
    ``i``); always below :data:`~dm1.eval.seeds.EVAL_SEED_OFFSET`, so no evaluation scene is trained on."""
    value = (seed * 10_000 + iteration) * _SEEDS_PER_ITERATION
    if value + _SEEDS_PER_ITERATION > EVAL_SEED_OFFSET:
        raise ValueError(f"seed {seed} with iteration {iteration} reaches the evaluation seeds")
    return value


#: the layer the fine-tuning dispersion hooks (:attr:`FinetuneConfig.dispersion_weight`)
DISPERSED_LAYER = "cond_embed"


def fine_tuning_dispersion(net: torch.nn.Module, recipe: dict | None, weight: float) -> Dispersion:
    """The dispersive term kept during fine-tuning: the pretrained ``recipe``'s regularizer (its stored
    ``dispersion`` and ``dispersion_kwargs``; InfoNCE-L2 when it had none or none is stored) on
    ``net``'s :data:`DISPERSED_LAYER`, at ``weight``."""
    stored = recipe_fields_now(recipe) if isinstance(recipe, dict) else {}
    name, options = stored.get("dispersion"), stored.get("dispersion_kwargs") or {}
    if name is None:
        name, options = "infonce_l2", {}
    return Dispersion(net, [DISPERSED_LAYER], REGULARIZERS[name](**options), weight)


class Finetuner:
    """PPO on ``config.init``'s policy, writing to ``out`` (module docstring).

    Args:
        config: the run.
        out: the run folder.
        resume: continue from ``out/finetune.pt`` (an error if it is missing or from another config).
    """

    def __init__(self, config: FinetuneConfig, out: str | Path, resume: bool = False) -> None:
        check_range("num_envs", config.num_envs, high=_SEEDS_PER_ITERATION)
        self.config, self.out = config, Path(out)
        self.loaded = load_policy(config.init)
        spec = self.loaded.spec
        self.act_steps = spec.act_steps or spec.chunk_len
        std = {"init_std": config.init_std, "min_std": config.min_std, "max_std": config.max_std}
        policy = self.loaded.policy.train()
        self.actor = exploration_actor(policy, act_steps=self.act_steps, **std)
        self.reference = exploration_actor(
            copy.deepcopy(policy), act_steps=self.act_steps, **std
        ).requires_grad_(False)
        self.critic = value_network(spec)
        self.loss = ClipPPOLoss(
            self.actor,
            self.critic,
            clip_epsilon=config.clip_epsilon,
            entropy_bonus=False,
            normalize_advantage=True,
        )
        self.gae = GAE(
            gamma=config.gamma, lmbda=config.gae_lambda, value_network=self.critic, average_gae=False
        )
        head = self.actor.module[0]
        net = head.policy.velocity_net
        if config.freeze_encoder:
            net.cond_embed.requires_grad_(False)
        self.dispersion = (
            fine_tuning_dispersion(net, self.loaded.extra.get("recipe"), config.dispersion_weight)
            if config.dispersion_weight
            else None
        )
        self.optimizer = torch.optim.AdamW(
            [
                {"params": [p for p in net.parameters() if p.requires_grad], "lr": config.actor_lr},
                {"params": [head.std_logit], "lr": config.std_lr, "weight_decay": 0.0},
                {"params": list(self.critic.parameters()), "lr": config.critic_lr},
            ]
        )
        self.iteration, self.train_seconds = 0, 0.0
        if resume:
            self._resume()
        self.noise = torch.Generator()
        self.env = decision_env(
            self.loaded,
            config.num_envs,
            iteration_seed(config.seed, self.iteration),
            config.max_episode_steps,
        )
        self.collector = Collector(
            self.env,
            collection_policy(self.actor, self.noise),
            frames_per_batch=config.decisions,
            total_frames=-1,
        )
        self.logs = [CSVLog(self.out, self.iteration)]
        if tensorboard_available():
            self.logs.append(TensorBoardLog(self.out, self.iteration))

    def _resume(self) -> None:
        path = self.out / CHECKPOINT_NAME
        state = load_checkpoint(path, required=("iteration", "actor", "critic", "optimizer", "config"))
        # a field added after the run was written held its default then
        defaults = {f.name: f.default for f in fields(FinetuneConfig)}
        stored = {k: v for k, v in (defaults | state["config"]).items() if k not in _RESUMABLE_CHANGES}
        asked = {k: v for k, v in self.config.to_dict().items() if k not in _RESUMABLE_CHANGES}
        if stored != asked:
            changed = sorted(k for k in asked if stored.get(k) != asked[k])
            raise CheckpointError(
                f"{path}: another fine-tuning configuration (differs in {changed}); use another --out"
            )
        check_weights(state["actor"], path, "actor", like=self.actor.state_dict())
        check_weights(state["critic"], path, "critic", like=self.critic.state_dict())
        check_optimizer_state(state["optimizer"], path)
        try:
            self.actor.load_state_dict(state["actor"])
            self.critic.load_state_dict(state["critic"])
            self.optimizer.load_state_dict(state["optimizer"])
        except (RuntimeError, ValueError, KeyError, TypeError) as err:
            raise CheckpointError(f"{path}: does not match this actor, critic or optimizer: {err}") from err
        self.iteration, self.train_seconds = int(state["iteration"]), float(state["train_seconds"])

    def run(self, progress: bool = True) -> list[dict]:
        """Run the iterations left; returns their log rows."""
        from tqdm.auto import tqdm

        rows = []
        bar = tqdm(
            total=self.config.iterations, initial=self.iteration, desc="fine-tune", disable=not progress
        )
        try:
            while self.iteration < self.config.iterations:
                start = time.perf_counter()
                row = self.step()
                self.train_seconds += time.perf_counter() - start
                self.iteration += 1
                row |= {"step": self.iteration, "train_minutes": round(self.train_seconds / 60, 3)}
                self._save()
                if self.config.mcap_episodes and self._keeps_snapshot():
                    self._log_exploring_episodes()
                for log in self.logs:
                    log.append(row)
                rows.append(row)
                bar.set_postfix(success=f"{row['success_rate']:.2f}", std=f"{row['exploration_std']:.3f}")
                bar.update()
        finally:
            bar.close()
            self.collector.shutdown()
            for log in self.logs:
                log.close()
        return rows

    def step(self) -> dict:
        """One iteration: collect, advantages, update; returns its statistics."""
        config, k = self.config, self.iteration
        seed = iteration_seed(config.seed, k)
        self.collector.set_seed(seed, static_seed=True)
        self.noise.manual_seed(seed)
        torch.manual_seed(seed)  # the exploration draws: torchrl's actor samples from the global generator
        self.collector.reset()
        with torch.no_grad():
            batch = self.collector.rollout().clone()
            self.gae(batch)
        for key in ("advantage", "value_target", "action_log_prob"):
            if not torch.isfinite(batch[key]).all():
                raise NonFiniteLossError(f"iteration {k}: the collected batch's {key!r} is not finite")
        stats = _episode_stats(batch) | self._drift(batch)
        minibatch_order = torch.Generator().manual_seed(seed)
        stats |= self._update(batch.reshape(-1), warmup=k < config.critic_warmup, generator=minibatch_order)
        done = k + 1
        # env steps: act_steps per decision, an upper bound where an episode ended inside a chunk
        return stats | {
            "decisions": config.decisions * done,
            "env_steps": config.decisions * self.act_steps * done,
        }

    def _drift(self, batch: TensorDictBase) -> dict:
        """Exploration std, KL of the actor's chunk distribution to the pretrained one on ``batch``,
        explained variance of the critic's values."""
        obs = batch.select(*self.actor.module[0].in_keys)
        with torch.no_grad():
            now, start = self.actor.get_dist(obs.clone()), self.reference.get_dist(obs.clone())
            kl = distributions.kl_divergence(now, start).mean()
        value, target = batch["state_value"], batch["value_target"]
        spread = target.var()  # explained variance is undefined (NaN) when every target is the same
        explained = 1 - (target - value).var() / spread if spread > 0 else torch.tensor(float("nan"))
        std = self.actor.module[0].std()
        return {
            "exploration_std": float(std.detach().mean()),
            "kl_to_start": float(kl),
            "explained_variance": float(explained),
        }

    def _update(self, flat: TensorDictBase, warmup: bool, generator: torch.Generator) -> dict:
        config = self.config
        params = [p for group in self.optimizer.param_groups for p in group["params"]]
        sums = {
            "loss_objective": 0.0,
            "loss_critic": 0.0,
            "loss_bc": 0.0,
            "loss_dispersive": 0.0,
            "clip_fraction": 0.0,
        }
        steps = 0
        for _ in range(config.ppo_epochs):
            for rows in torch.randperm(flat.shape[0], generator=generator).split(config.minibatch):
                minibatch = flat[rows]
                dispersed = self.dispersion is not None and not warmup
                with self.dispersion.capture() if dispersed else contextlib.nullcontext() as features:
                    out = self.loss(minibatch)
                loss = out["loss_critic"]
                bc, dispersive = torch.zeros(()), torch.zeros(())
                if not warmup:
                    loss = loss + out["loss_objective"]
                    if config.bc_weight:
                        bc = self._bc_loss(minibatch)
                        loss = loss + config.bc_weight * bc
                    if dispersed:
                        dispersive = self.dispersion(features)["loss_dispersive"]
                        loss = loss + dispersive
                if not torch.isfinite(loss):
                    terms = {key: float(out[key]) for key in ("loss_objective", "loss_critic")}
                    raise NonFiniteLossError(
                        f"iteration {self.iteration}: the PPO loss is {float(loss)} ({terms}, bc {float(bc)}, "
                        f"dispersive {float(dispersive)})"
                    )
                self.optimizer.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(params, config.max_grad_norm)
                self.optimizer.step()
                for key, value in (
                    ("loss_objective", out["loss_objective"]),
                    ("loss_critic", out["loss_critic"]),
                    ("loss_bc", bc),
                    ("loss_dispersive", dispersive),
                    ("clip_fraction", out["clip_fraction"]),
                ):
                    sums[key] += float(value.detach()) if torch.is_tensor(value) else float(value)
                steps += 1
        return {key: value / steps for key, value in sums.items()}

    def _bc_loss(self, minibatch: TensorDictBase) -> torch.Tensor:
        """Mean squared distance of the actor's chunk mean to the pretrained one, same observation and noise."""
        keys = self.actor.module[0].in_keys
        loc = self.actor.module[0](minibatch.select(*keys).clone())["loc"]
        with torch.no_grad():
            start = self.reference.module[0](minibatch.select(*keys).clone())["loc"]
        return (loc - start).pow(2).mean()

    def _save(self) -> None:
        save_checkpoint(
            {
                "iteration": self.iteration,
                "train_seconds": self.train_seconds,
                "actor": self.actor.state_dict(),
                "critic": self.critic.state_dict(),
                "optimizer": self.optimizer.state_dict(),
                "config": self.config.to_dict(),
            },
            self.out / CHECKPOINT_NAME,
        )
        self.save_policy(self.out / POLICY_NAME)
        if self._keeps_snapshot():
            self.save_policy(self.out / SNAPSHOT_DIR / f"iteration_{self.iteration:05d}.pt")

    def _keeps_snapshot(self) -> bool:
        return bool(self.config.keep_every) and self.iteration % self.config.keep_every == 0

    def _log_exploring_episodes(self) -> None:
        """``mcap_episodes`` episodes of the exploring policy as it is now, as MCAP logs in
        ``<out>/mcap/iteration_<k>/`` (method ``<name>_exploring``): chunks drawn as PPO draws them,
        noise included, on the evaluation scenes of seed ``config.seed`` (logged, never trained on)."""
        from dm1.eval import EvalSetup, evaluate
        from dm1.rollout_log import EpisodeRecorder

        config = self.config
        generator = torch.Generator().manual_seed(iteration_seed(config.seed, self.iteration))
        policy = ExploringPolicy(self.actor.module[0], generator)
        setup = EvalSetup.for_policy(
            self.loaded,
            episodes=config.mcap_episodes,
            seed=config.seed,
            act_steps=self.act_steps,
            max_episode_steps=config.max_episode_steps,
            method=f"{config.name}_exploring",
        )
        setup = replace(setup, chunk_len=self.act_steps)  # each drawn chunk is one decision, executed whole
        folder = self.out / "mcap" / f"iteration_{self.iteration:05d}"
        nfe = self.actor.module[0].policy.nfe
        evaluate(
            policy,
            setup,
            episode_callback=EpisodeRecorder.for_setup(folder, setup, config.mcap_episodes, nfe),
        )

    def save_policy(self, path: Path) -> Path:
        """The fine-tuned policy as a checkpoint :func:`~dm1.train.load_policy` reads (its weights as the
        ``ema`` entry, the pretrained spec and normaliser, and how it was fine-tuned)."""
        extra = {key: self.loaded.extra[key] for key in POLICY_ENTRIES if key in self.loaded.extra}
        extra["finetune"] = {
            "config": self.config.to_dict(),
            "iteration": self.iteration,
            "finetune_minutes": round(self.train_seconds / 60, 2),
        }
        net = self.actor.module[0].policy.velocity_net
        return save_checkpoint({"step": self.iteration, "ema": net.state_dict(), "extra": extra}, path)


def _episode_stats(batch: TensorDictBase) -> dict:
    """Success rate and mean return of the episodes that ended in ``batch`` (NaN when none did)."""
    done = batch["next", "done"].squeeze(-1)
    ended = int(done.sum())
    success = batch["next", "success"].squeeze(-1)[done]
    returns = _episode_returns(batch)
    return {
        "episodes": ended,
        "success_rate": float(success.float().mean()) if ended else math.nan,
        "return": float(returns.mean()) if returns.numel() else math.nan,
    }


def _episode_returns(batch: TensorDictBase) -> torch.Tensor:
    """Undiscounted return of each episode that ended in ``batch`` ``[num_envs, T]`` (started in it or not)."""
    reward = batch["next", "reward"].squeeze(-1)
    done = batch["next", "done"].squeeze(-1)
    if reward.ndim == 1:
        reward, done = reward[None], done[None]
    returns = []
    for env_reward, env_done in zip(reward, done, strict=True):
        total = 0.0
        for r, d in zip(env_reward.tolist(), env_done.tolist(), strict=True):
            total += r
            if d:
                returns.append(total)
                total = 0.0
    return torch.tensor(returns)
