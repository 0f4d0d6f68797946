"""``evaluate(policy, setup)``: success rate, returns and timings of a chunk policy on a dm1 task.

Each env is rolled out by :func:`dm1.eval.rollout.roll_out_env`: a torchrl
:class:`~torchrl.collectors.Collector` over a single :func:`dm1.envs.make_env` env, with the policy
wrapped by :func:`dm1.envs.execute_chunks`. One env runs in-process; with ``num_envs > 1`` each env runs
with its own copy of the policy in its own worker process (:mod:`dm1.eval.workers`), and the parent only
receives each env's counted episodes at the end.

Which episodes count: env ``i`` of ``n`` owns a quota of ``episodes // n`` episodes, plus one for the
first ``episodes % n`` envs, and only its first ``quota`` finished episodes are counted; later ones are
discarded. Every env's episode sequence is fixed by its seed, so the counted set does not depend on the
outcomes (taking the first ``episodes`` to finish would favour short, i.e. successful, episodes) nor on
timing: env ``i`` gives the same episodes as a one-env evaluation with that env's seed.
An episode ends at success (``terminated``) or at the episode limit (``truncated``).

Sharded over processes (``distributed=``, e.g. under ``torchrun``): the ``num_envs`` envs are dealt to
the ranks round robin (rank ``r`` rolls out envs ``r, r + N, ...``, one in-process or several in
workers), and the rollouts are gathered on every rank in env order. Because an env's episodes depend
only on its seed, the counted episodes and the success rate are those of a one-process evaluation with
the same ``num_envs`` and ``seed``; only the timings differ. Ranks with no env (``num_envs`` < ranks)
wait for the others.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import replace

from tensordict.nn import TensorDictModuleBase

from dm1.envs import env_seeds
from dm1.eval.progress import EpisodeProgress, ProgressBar
from dm1.eval.results import EvalResult, write_json
from dm1.eval.rollout import EnvRollout, Episode, roll_out_env
from dm1.eval.seeds import eval_base_seed
from dm1.eval.setup import EvalSetup
from dm1.eval.sharding import gather_rollouts
from dm1.eval.stats import wilson_interval
from dm1.eval.workers import roll_out_in_workers
from dm1.samplers import sampler_name
from dm1.utils.distributed import DistributedContext

__all__ = ["Episode", "EpisodeCallback", "evaluate"]

EpisodeCallback = Callable[[Episode], None]
"""Called once per counted episode, in env order and then episode order (e.g. to log it to MCAP)."""


def _quotas(episodes: int, num_envs: int) -> list[int]:
    return [episodes // num_envs + (i < episodes % num_envs) for i in range(num_envs)]


def _set_sampler(policy: TensorDictModuleBase, name: str | None, nfe: int | None) -> str | None:
    """Set sampler ``name`` (at ``nfe``) on the policy when given; the name of its sampler (``None``: it
    has no dm1 sampler)."""
    if name is not None:
        if not hasattr(policy, "use_sampler"):
            raise ValueError(
                f"sampler={name!r} given but {type(policy).__name__} has no 'use_sampler' method"
            )
        policy.use_sampler(name, nfe)
    return sampler_name(getattr(policy, "sampler", None))


def _set_nfe(policy: TensorDictModuleBase, nfe: int | None) -> int | None:
    if nfe is not None:
        if not hasattr(policy, "nfe"):
            raise ValueError(f"nfe={nfe} given but {type(policy).__name__} has no 'nfe' attribute")
        policy.nfe = nfe
    return getattr(policy, "nfe", None)


def _throughput(rollouts: Sequence[EnvRollout]) -> tuple[float, float]:
    """(env steps/s over the span of all collection windows, policy share of the envs' collection time)."""
    wall = max(r.end for r in rollouts) - min(r.start for r in rollouts)
    busy = sum(r.end - r.start for r in rollouts)
    policy_time = sum(sum(r.durations) for r in rollouts)
    return sum(r.frames for r in rollouts) / wall, policy_time / busy


def _roll_out(
    policy: TensorDictModuleBase,
    setup: EvalSetup,
    envs: Sequence[int],
    seeds: Sequence[int],
    quotas: Sequence[int],
    keep: bool,
    bar: ProgressBar | None,
) -> list[EnvRollout]:
    """The rollouts of the envs ``envs`` (indices into ``seeds`` / ``quotas``): one env in this process,
    several in worker processes, none when this rank has no env."""
    if not envs:
        return []
    if len(envs) == 1:
        (i,) = envs
        return [
            roll_out_env(
                policy, setup, i, seeds[i], quotas[i], keep, on_episodes=bar, deadline_s=setup.deadline_s
            )
        ]
    return roll_out_in_workers(
        policy, setup, [seeds[i] for i in envs], [quotas[i] for i in envs], keep, bar, env_indices=envs
    )


def evaluate(
    policy: TensorDictModuleBase,
    setup: EvalSetup,
    *,
    out: str | os.PathLike | None = None,
    episode_callback: EpisodeCallback | None = None,
    progress: bool | EpisodeProgress = False,
    distributed: DistributedContext | None = None,
) -> EvalResult:
    """Roll ``policy`` out in ``setup`` until ``setup.episodes`` episodes are counted and summarise them.

    Args:
        policy: TensorDict module reading the env's observation keys (``"observation"``
            ``[*B, T_obs, obs_dim]``, images) and writing ``"action"`` ``[*B, H, action_dim]`` in ``[-1, 1]``.
            It is put in eval mode; with ``setup.sampler`` given, ``policy.use_sampler`` switches to it;
            with ``setup.nfe`` given, ``policy.nfe`` is set to it; with
            ``setup.num_envs > 1`` it must be picklable (each worker gets a copy).
        setup: the task, observation setup, counts, seed and limits (:class:`~dm1.eval.EvalSetup`;
            :meth:`~dm1.eval.EvalSetup.for_policy` builds it from a loaded policy's spec).
        out: if given, the result's JSON is written there (atomically).
        episode_callback: called in the calling process with each counted :class:`Episode`, including
            its trajectory, after all rollouts (and after ``out`` is written), in env order and then
            episode order.
        progress: ``True``: show a progress bar (counted episodes, successes so far, env steps/s) on
            stderr; an :data:`~dm1.eval.progress.EpisodeProgress` callable: called as the bar would be, in
            the calling process, as each batch of episodes is counted (e.g. to watch a long evaluation).
        distributed: this process's rank among several evaluating processes (module docstring); every
            rank must call ``evaluate`` with the same arguments. Rank 0 alone writes ``out``, shows the
            progress bar (of its own envs) and calls ``episode_callback`` (with every rank's episodes);
            every rank returns the same result. An error on any rank is raised on every rank
            (:class:`~dm1.eval.sharding.ShardedEvaluationError`).
    """
    num_envs = min(setup.num_envs, setup.episodes)
    chunk_len = setup.chunk_len if setup.chunk_len is not None else getattr(policy, "chunk_len", None)
    setup = replace(setup, num_envs=num_envs, chunk_len=chunk_len, max_episode_steps=setup.episode_limit)
    seeds = env_seeds(eval_base_seed(setup.seed, num_envs), num_envs)
    sampler = _set_sampler(policy, setup.sampler, setup.nfe)
    nfe = _set_nfe(policy, setup.nfe)
    policy.eval()
    distributed = distributed if distributed is not None else DistributedContext()
    quotas = _quotas(setup.episodes, num_envs)
    keep = distributed.all_gather_object(episode_callback is not None)[0]  # rank 0's callback decides
    own = distributed.owned(range(num_envs))
    bar = None
    if callable(progress) and distributed.is_main:
        bar = progress
    elif progress and distributed.is_main:
        bar = ProgressBar(sum(quotas[i] for i in own), desc=f"eval {setup.task} {setup.method} nfe={nfe}")
    try:
        rollouts = gather_rollouts(
            distributed, own, seeds, lambda: _roll_out(policy, setup, own, seeds, quotas, keep, bar)
        )
    finally:
        if isinstance(bar, ProgressBar):
            bar.close()
    counted = [e for r in rollouts for e in r.episodes]
    durations = [d for r in rollouts for d in r.durations]
    steps_per_s, policy_fraction = _throughput(rollouts)
    successes = [e.success for e in counted]
    result = EvalResult(
        task=setup.task,
        method=setup.method,
        nfe=nfe,
        sampler=sampler,
        episodes=len(counted),
        success_rate=sum(successes) / len(counted),
        success_ci95=wilson_interval(sum(successes), len(counted)),
        mean_return=sum(e.return_ for e in counted) / len(counted),
        mean_length=sum(e.length for e in counted) / len(counted),
        latency_ms=1000 * sum(durations) / max(len(durations), 1),
        policy_calls=len(durations),
        policy_time_fraction=policy_fraction,
        env_steps_per_s=steps_per_s,
        num_envs=num_envs,
        seed=setup.seed,
        env_seeds=seeds,
        chunk_len=rollouts[0].chunk_len,
        act_steps=rollouts[0].act_steps,
        max_episode_steps=setup.max_episode_steps,
        obs=setup.obs,
        episode_success=successes,
        episode_return=[e.return_ for e in counted],
        episode_length=[e.length for e in counted],
    )
    if out is not None and distributed.is_main:
        write_json(result.to_dict(), out)  # before the callbacks: a crash while logging keeps the result
    if episode_callback is not None and distributed.is_main:
        for episode in counted:
            episode_callback(episode)
    return result
