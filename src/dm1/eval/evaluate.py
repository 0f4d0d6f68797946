"""``evaluate``: success rate, returns and timings of a chunk policy on a dm1 task.

Rollouts run with a torchrl :class:`~torchrl.collectors.Collector` over :func:`dm1.envs.make_env`
(a ``ParallelEnv`` for ``num_envs > 1``), with the policy wrapped by :func:`dm1.envs.execute_chunks`.

Which episodes count: env ``i`` of ``n`` owns a quota of ``episodes // n`` episodes, plus one for the
first ``episodes % n`` envs, and only its first ``quota`` finished episodes are counted; later ones are
discarded. Every env's episode sequence is fixed by its seed, so the counted set does not depend on the
outcomes (taking the first ``episodes`` to finish would favour short, i.e. successful, episodes).
An episode ends at success (``terminated``) or at the horizon (``truncated``).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector

from dm1.envs import env_seeds, execute_chunks, make_env
from dm1.eval.results import EvalResult, write_json
from dm1.eval.seeds import eval_base_seed
from dm1.eval.stats import wilson_interval
from dm1.eval.timing import TimedPolicy
from dm1.normalize import MinMaxNormalizer
from dm1.tasks import get_task

__all__ = ["Episode", "EpisodeCallback", "evaluate"]


@dataclass(frozen=True)
class Episode:
    """One counted episode: ``env_index``, its ``index`` among that env's episodes, the outcome, and
    ``trajectory`` (TensorDict ``[length]`` of collected steps) when an episode callback asked for it."""

    env_index: int
    index: int
    success: bool
    return_: float
    length: int
    trajectory: TensorDictBase | None = None


EpisodeCallback = Callable[[Episode], None]
"""Called once per counted episode, in completion order (e.g. to log it to MCAP)."""


class _EpisodeBook:
    """Turns collector batches ``[n, T]`` into counted :class:`Episode` records (module docstring)."""

    def __init__(self, quotas: Sequence[int], keep_trajectories: bool) -> None:
        self.quotas = list(quotas)
        self.keep = keep_trajectories
        self.episodes: list[Episode] = []
        self._finished = [0] * len(quotas)
        self._return = [0.0] * len(quotas)
        self._pieces: list[list[TensorDictBase]] = [[] for _ in quotas]

    @property
    def complete(self) -> bool:
        return all(f >= q for f, q in zip(self._finished, self.quotas, strict=True))

    def add(self, batch: TensorDictBase, callback: EpisodeCallback | None) -> None:
        rewards = batch["next", "reward"].reshape(batch.shape).tolist()
        dones = batch["next", "done"].reshape(batch.shape).tolist()
        for i in range(batch.shape[0]):
            start = 0
            for t in range(batch.shape[1]):
                self._return[i] += rewards[i][t]
                if dones[i][t]:
                    self._finish(i, batch[i, start : t + 1], callback)
                    start = t + 1
            if self.keep and start < batch.shape[1] and self._finished[i] < self.quotas[i]:
                self._pieces[i].append(batch[i, start:])

    def _finish(self, i: int, tail: TensorDictBase, callback: EpisodeCallback | None) -> None:
        if self._finished[i] < self.quotas[i]:
            trajectory = torch.cat([*self._pieces[i], tail]) if self.keep else None
            episode = Episode(
                env_index=i,
                index=self._finished[i],
                success=bool(tail["next", "success"][-1].item()),
                return_=self._return[i],
                length=int(tail["next", "step_count"][-1].item()),
                trajectory=trajectory,
            )
            self.episodes.append(episode)
            if callback is not None:
                callback(episode)
        self._finished[i] += 1
        self._return[i] = 0.0
        self._pieces[i] = []


def _quotas(episodes: int, num_envs: int) -> list[int]:
    return [episodes // num_envs + (i < episodes % num_envs) for i in range(num_envs)]


def _set_steps(policy: TensorDictModuleBase, steps: int | None) -> int | None:
    if steps is not None:
        if not hasattr(policy, "steps"):
            raise ValueError(f"steps={steps} given but {type(policy).__name__} has no 'steps' attribute")
        policy.steps = steps
    return getattr(policy, "steps", None)


def evaluate(
    policy: TensorDictModuleBase,
    task: str,
    episodes: int = 50,
    num_envs: int = 1,
    steps: int | None = None,
    seed: int = 0,
    normalizer: MinMaxNormalizer | None = None,
    obs: str = "low_dim",
    cameras: Sequence[str] | None = None,
    image_size: int = 84,
    obs_horizon: int = 1,
    act_steps: int | None = None,
    horizon: int | None = None,
    method: str = "unknown",
    out: str | None = None,
    episode_callback: EpisodeCallback | None = None,
) -> EvalResult:
    """Roll ``policy`` out until ``episodes`` episodes are counted and summarise them.

    Args:
        policy: TensorDict module reading the env's observation keys (``"observation"``
            ``[*B, T_obs, obs_dim]``, images) and writing ``"action"`` ``[*B, H, action_dim]`` in ``[-1, 1]``.
            It is put in eval mode; with ``steps`` given, ``policy.steps`` is set to it (NFE).
        task: a name from :data:`dm1.tasks.TASKS`.
        episodes: episodes to count (module docstring).
        num_envs: parallel envs (worker processes when > 1); capped at ``episodes``.
        steps: number of function evaluations to set on the policy, or ``None`` to leave it.
        seed: evaluation seed (>= 0); env seeds follow :mod:`dm1.eval.seeds`.
        normalizer, obs, cameras, image_size, obs_horizon, horizon: passed to :func:`dm1.envs.make_env`.
        act_steps: actions executed per chunk (default: the chunk length).
        method: label stored in the result.
        out: if given, the result's JSON is written there (atomically).
        episode_callback: called with each counted :class:`Episode`, including its trajectory.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    num_envs = min(num_envs, episodes)
    base_seed = eval_base_seed(seed, num_envs)
    nfe = _set_steps(policy, steps)
    policy.eval()
    horizon = get_task(task).horizon if horizon is None else horizon
    env = make_env(
        task,
        obs=obs,
        cameras=cameras,
        image_size=image_size,
        num_envs=num_envs,
        seed=base_seed,
        normalizer=normalizer,
        obs_horizon=obs_horizon,
        horizon=horizon,
    )
    timed = TimedPolicy(policy)
    book = _EpisodeBook(_quotas(episodes, num_envs), keep_trajectories=episode_callback is not None)
    try:
        actor, env, chunk_horizon, act_steps = execute_chunks(timed, env, act_steps)
        collector = Collector(env, actor, frames_per_batch=num_envs * min(horizon, 50), total_frames=-1)
        timed.durations.clear()  # drop the probing calls of execute_chunks and the collector
        frames, start = 0, time.perf_counter()
        for batch in collector:
            frames += batch.numel()
            book.add(batch if num_envs > 1 else batch.unsqueeze(0), episode_callback)
            if book.complete:
                break
        wall = time.perf_counter() - start
        collector.shutdown()
    finally:
        if not env.is_closed:
            env.close()
    counted = sorted(book.episodes, key=lambda e: (e.env_index, e.index))
    successes = [e.success for e in counted]
    result = EvalResult(
        task=task,
        method=method,
        steps=nfe,
        episodes=len(counted),
        success_rate=sum(successes) / len(counted),
        success_ci95=wilson_interval(sum(successes), len(counted)),
        mean_return=sum(e.return_ for e in counted) / len(counted),
        mean_length=sum(e.length for e in counted) / len(counted),
        latency_ms=1000 * sum(timed.durations) / max(len(timed.durations), 1),
        policy_calls=len(timed.durations),
        policy_time_fraction=sum(timed.durations) / wall,
        env_steps_per_s=frames / wall,
        num_envs=num_envs,
        seed=seed,
        env_seeds=env_seeds(base_seed, num_envs),
        chunk_horizon=chunk_horizon,
        act_steps=act_steps,
        horizon=horizon,
        obs=obs,
        episode_success=successes,
        episode_return=[e.return_ for e in counted],
        episode_length=[e.length for e in counted],
    )
    if out is not None:
        write_json(result.to_dict(), out)
    return result
