"""Rolling a chunk policy out in one env until that env's episode quota is counted.

:func:`roll_out_env` is the unit of work of :func:`dm1.eval.evaluate`: it runs in-process for one env
and once per worker process for several (:mod:`dm1.eval.workers`). It builds a single
:func:`dm1.envs.make_env` env with the given seed, wraps the policy with
:func:`dm1.envs.execute_chunks`, and steps a torchrl :class:`~torchrl.collectors.Collector` until the
env has finished ``quota`` episodes. Only the first ``quota`` finished episodes are counted; the rest of
the last batch is discarded. An episode ends at success (``terminated``) or at the episode limit
(``truncated``). A NaN or inf action stops the rollout with a
:class:`~dm1.eval.finite.NonFiniteActionError` naming the env, episode and control step.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector

from dm1.envs import execute_chunks, make_env
from dm1.eval.finite import FiniteActions
from dm1.eval.progress import EpisodeProgress
from dm1.eval.setup import EvalSetup
from dm1.eval.timing import TimedPolicy

__all__ = ["EnvRollout", "Episode", "roll_out_env"]

MAX_BATCH_STEPS = 50
"""Collector batches hold ``min(max_episode_steps, MAX_BATCH_STEPS)`` control steps."""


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


@dataclass
class EnvRollout:
    """What :func:`roll_out_env` returns for one env."""

    episodes: list[Episode]
    """The counted episodes, in order."""
    durations: list[float] = field(default_factory=list)
    """Seconds of each policy forward call during collection."""
    frames: int = 0
    """Control steps collected (counted or not)."""
    start: float = 0.0
    """``time.monotonic()`` when collection started (comparable across processes on one machine; a sharded
    evaluation makes it relative to an origin all ranks share, :mod:`dm1.eval.sharding`)."""
    end: float = 0.0
    """``time.monotonic()`` when the quota was complete."""
    chunk_len: int = 0
    act_steps: int = 0


class _EpisodeBook:
    """Turns one env's collector batches ``[T]`` into counted :class:`Episode` records."""

    def __init__(self, env_index: int, quota: int, keep_trajectories: bool) -> None:
        self.env_index, self.quota, self.keep = env_index, quota, keep_trajectories
        self.episodes: list[Episode] = []
        self._finished = 0
        self._return = 0.0
        self._pieces: list[TensorDictBase] = []

    @property
    def complete(self) -> bool:
        return self._finished >= self.quota

    @property
    def started(self) -> int:
        """Index of the episode being played (the number finished so far)."""
        return self._finished

    def add(self, batch: TensorDictBase) -> list[Episode]:
        """Counts the episodes that finish in ``batch``; returns those newly counted."""
        counted = len(self.episodes)
        rewards = batch["next", "reward"].reshape(-1).tolist()
        dones = batch["next", "done"].reshape(-1).tolist()
        start = 0
        for t, (reward, done) in enumerate(zip(rewards, dones, strict=True)):
            self._return += reward
            if done:
                self._finish(batch[start : t + 1])
                start = t + 1
        if self.keep and start < len(rewards) and not self.complete:
            self._pieces.append(batch[start:])
        return self.episodes[counted:]

    def _finish(self, tail: TensorDictBase) -> None:
        if not self.complete:
            self.episodes.append(
                Episode(
                    env_index=self.env_index,
                    index=self._finished,
                    success=bool(tail["next", "success"][-1].item()),
                    return_=self._return,
                    length=int(tail["next", "step_count"][-1].item()),
                    trajectory=torch.cat([*self._pieces, tail]) if self.keep else None,
                )
            )
        self._finished += 1
        self._return = 0.0
        self._pieces = []


def roll_out_env(
    policy: TensorDictModuleBase,
    setup: EvalSetup,
    env_index: int,
    seed: int,
    quota: int,
    keep_trajectories: bool,
    before_collection: Callable[[], None] | None = None,
    on_episodes: EpisodeProgress | None = None,
    deadline_s: float | None = None,
) -> EnvRollout:
    """Counts the first ``quota`` episodes of env ``env_index`` (seeded with ``seed``) under ``policy``, in
    the env ``setup`` describes (its task, observations, episode limit, executed actions; its counts and
    NFE are the caller's business).

    ``policy`` must already be in eval mode with its NFE set. ``before_collection``, if given, is
    called once the env and actor are built, just before collection starts (workers use it to start
    together). ``on_episodes``, if given, is called with each batch of newly counted episodes'
    successes (:mod:`dm1.eval.progress`). ``deadline_s``: a ``TimeoutError`` naming the env and its seed
    if the quota is not complete that many seconds after the env was built. torch's global generator is seeded with ``seed`` for the rollout (and restored after),
    so the policy's sampling noise, like the env, is fixed by the seed: the same evaluation gives the
    same episodes.
    """
    with torch.random.fork_rng(devices=[]):  # the caller's generator is left as it was
        torch.manual_seed(seed)
        env = make_env(
            setup.task,
            obs=setup.obs,
            cameras=list(setup.cameras) or None,
            image_size=setup.image_size,
            seed=seed,
            normalizer=setup.normalizer,
            obs_horizon=setup.obs_horizon,
            max_episode_steps=setup.episode_limit,
        )
        book = _EpisodeBook(env_index, quota, keep_trajectories)
        timed = TimedPolicy(policy)
        guarded = FiniteActions(timed, lambda: f"env {env_index} (seed {seed}), episode {book.started}")
        try:
            actor, env, chunk_len, act_steps = execute_chunks(guarded, env, setup.act_steps, setup.chunk_len)
            frames_per_batch = min(setup.episode_limit, MAX_BATCH_STEPS)
            collector = Collector(env, actor, frames_per_batch=frames_per_batch, total_frames=-1)
            if before_collection is not None:
                before_collection()
            timed.durations.clear()  # drop the probing calls of execute_chunks and the collector
            frames, start = 0, time.monotonic()
            for batch in collector:
                frames += batch.numel()
                new = book.add(batch)
                if new and on_episodes is not None:
                    on_episodes(env_index, [e.success for e in new], frames)
                if book.complete:
                    break
                if deadline_s is not None and time.monotonic() - start > deadline_s:
                    raise TimeoutError(
                        f"evaluation env {env_index} (seed {seed}) counted {len(book.episodes)} of {quota} "
                        f"episodes in {deadline_s:.0f} s (deadline_s)"
                    )
            end = time.monotonic()
            collector.shutdown()
        finally:
            if not env.is_closed:
                env.close()
        return EnvRollout(book.episodes, list(timed.durations), frames, start, end, chunk_len, act_steps)
