"""Running :func:`dm1.eval.rollout.roll_out_env` for several envs, one spawn-started worker process each.

Each worker gets its own copy of the policy (pickled by value in the parent) and builds its own single
env and chunk-executing actor, so the env and the policy step together inside the worker and the parent
only receives one :class:`~dm1.eval.rollout.EnvRollout` per env at the end. There is no per-step
inter-process round trip (the cost of a ``ParallelEnv`` driven by a policy in the parent).

Workers run single-threaded (``OMP_NUM_THREADS=1`` at start-up and ``torch.set_num_threads(1)``), build
their env, wait for each other at a barrier and then collect, so their collection windows overlap and
the throughput measured over them is that of the workers running together.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import pickle
import queue
import threading
import traceback
from collections.abc import Iterator, Sequence

import torch
from tensordict.nn import TensorDictModuleBase

from dm1.eval.progress import EpisodeProgress
from dm1.eval.rollout import EnvConfig, EnvRollout, roll_out_env

__all__ = ["roll_out_in_workers"]

START_TIMEOUT_S = 600.0
"""How long a worker waits at the start barrier for the others to build their envs."""

POLL_S = 1.0
"""How often the parent checks for workers that died without a result."""


def _worker(
    results: mp.Queue,
    barrier: threading.Barrier,
    payload: bytes,
    index: int,
    seed: int,
    quota: int,
    keep_trajectories: bool,
) -> None:
    """Worker entry point: puts ``("episodes", index, (successes, frames))`` as episodes are counted, then
    ``("done", index, pickled EnvRollout)`` or ``("error", index, traceback)``."""
    torch.set_num_threads(1)
    try:
        policy, config = pickle.loads(payload)
        rollout = roll_out_env(
            policy,
            config,
            index,
            seed,
            quota,
            keep_trajectories,
            before_collection=lambda: barrier.wait(START_TIMEOUT_S),
            on_episodes=lambda i, successes, frames: results.put(("episodes", i, (list(successes), frames))),
        )
        # pickled by value: a tensor put on the queue as is would be shared by file descriptor, which
        # needs this process alive when the parent unpickles it
        results.put(("done", index, pickle.dumps(rollout)))
    except BaseException:
        barrier.abort()
        results.put(("error", index, traceback.format_exc()))


@contextlib.contextmanager
def _single_threaded_children() -> Iterator[None]:
    """Sets ``OMP_NUM_THREADS=1`` in the environment that processes started in this block inherit."""
    old = os.environ.get("OMP_NUM_THREADS")
    os.environ["OMP_NUM_THREADS"] = "1"
    try:
        yield
    finally:
        if old is None:
            del os.environ["OMP_NUM_THREADS"]
        else:
            os.environ["OMP_NUM_THREADS"] = old


def _pickled(policy: TensorDictModuleBase, config: EnvConfig) -> bytes:
    try:
        return pickle.dumps((policy, config))
    except Exception as err:
        raise TypeError(
            f"evaluate with num_envs > 1 runs a copy of the policy in each worker process, so the policy "
            f"({type(policy).__name__}) and normalizer must be picklable: {err}"
        ) from err


def _gather(
    results: mp.Queue, processes: Sequence[mp.Process], on_episodes: EpisodeProgress | None
) -> list[EnvRollout]:
    """One rollout per worker, in env order; raises ``RuntimeError`` on a worker's failure or death.
    Progress messages go to ``on_episodes`` as they arrive."""
    done: dict[int, EnvRollout] = {}
    while len(done) < len(processes):
        try:
            kind, index, data = results.get(timeout=POLL_S)
        except queue.Empty:
            dead = [i for i, p in enumerate(processes) if i not in done and p.exitcode is not None]
            if dead and results.empty():
                i = dead[0]
                raise RuntimeError(
                    f"evaluation worker for env {i} exited with code {processes[i].exitcode} without a result"
                ) from None
            continue
        if kind == "episodes":
            if on_episodes is not None:
                on_episodes(index, *data)
        elif kind == "error":
            raise RuntimeError(f"evaluation worker for env {index} failed:\n{data}")
        else:
            done[index] = pickle.loads(data)
    return [done[i] for i in range(len(processes))]


def roll_out_in_workers(
    policy: TensorDictModuleBase,
    config: EnvConfig,
    seeds: Sequence[int],
    quotas: Sequence[int],
    keep_trajectories: bool,
    on_episodes: EpisodeProgress | None = None,
) -> list[EnvRollout]:
    """:func:`~dm1.eval.rollout.roll_out_env` for env ``i`` (seed ``seeds[i]``, quota ``quotas[i]``) in
    worker process ``i``; returns the rollouts in env order. ``on_episodes`` is called in this process
    as workers report counted episodes.

    Workers are started with the ``spawn`` method, so the policy (and ``config``) must be picklable and a
    script calling this must guard its entry point with ``if __name__ == "__main__":``.
    """
    payload = _pickled(policy, config)
    ctx = mp.get_context("spawn")
    results = ctx.Queue()
    barrier = ctx.Barrier(len(seeds))
    processes = [
        ctx.Process(
            target=_worker,
            args=(results, barrier, payload, i, seed, quota, keep_trajectories),
            name=f"dm1-eval-env{i}",
            daemon=True,
        )
        for i, (seed, quota) in enumerate(zip(seeds, quotas, strict=True))
    ]
    try:
        with _single_threaded_children():
            for process in processes:
                process.start()
        return _gather(results, processes, on_episodes)
    finally:
        for process in processes:
            if process.pid is not None:
                process.join(timeout=POLL_S)
                if process.is_alive():
                    process.terminate()
                    process.join()
        results.close()
