"""Running :func:`dm1.eval.rollout.roll_out_env` for several envs, one spawn-started worker process each.

Each worker gets its own copy of the policy (pickled by value in the parent) and builds its own single
env and chunk-executing actor, so the env and the policy step together inside the worker and the parent
only receives one :class:`~dm1.eval.rollout.EnvRollout` per env at the end. There is no per-step
inter-process round trip (the cost of a ``ParallelEnv`` driven by a policy in the parent).

Workers run single-threaded (``OMP_NUM_THREADS=1`` at start-up and ``torch.set_num_threads(1)``), build
their env, wait for each other at a barrier and then collect, so their collection windows overlap and
the throughput measured over them is that of the workers running together.

Nothing can hang the parent: each worker's rollout travels through a file (written atomically) and the
queue carries only small messages (a pipe write under ``PIPE_BUF`` bytes is atomic, so a worker that dies
mid-message leaves no partial message behind); each worker sends a heartbeat every
:data:`HEARTBEAT_S` seconds from a thread of its own, and the parent ends the evaluation with an error
naming the env and its seed when a worker falls silent for ``heartbeat_timeout_s`` (stopped, or killed
without an exit code yet), exits without a result, or the whole evaluation passes ``deadline_s``. The
silence clock of a worker starts at its first heartbeat: until then it is starting (spawning, importing
torch and the simulator, which takes tens of seconds on a loaded machine) and has
:data:`START_TIMEOUT_S` to say it is alive.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import pickle
import queue
import tempfile
import threading
import time
import traceback
from collections.abc import Iterator, Sequence
from pathlib import Path

import torch
from tensordict.nn import TensorDictModuleBase

from dm1.eval.progress import EpisodeProgress
from dm1.eval.rollout import EnvRollout, roll_out_env
from dm1.eval.setup import EvalSetup
from dm1.utils.atomic import atomic_path

__all__ = ["EvaluationWorkerError", "roll_out_in_workers"]

START_TIMEOUT_S = 600.0
"""How long a started worker may take to send its first heartbeat, and how long it waits at the start
barrier for the others to build their envs."""

POLL_S = 1.0
"""How often the parent checks for workers that died without a result."""

HEARTBEAT_S = 5.0
"""How often a worker tells the parent it is alive."""


class EvaluationWorkerError(RuntimeError):
    """An evaluation worker failed, died, fell silent or ran past the deadline; names the env and seed."""


def _heartbeat(results: mp.Queue, index: int, interval_s: float) -> None:
    while True:
        results.put(("alive", index, None))
        time.sleep(interval_s)


def _worker(
    results: mp.Queue,
    barrier: threading.Barrier,
    payload: bytes,
    index: int,
    env_index: int,
    seed: int,
    quota: int,
    keep_trajectories: bool,
    result_path: str,
    heartbeat_s: float,
) -> None:
    """Entry point of worker ``index``, rolling out env ``env_index``. Puts ``("alive", index, None)``
    every ``heartbeat_s`` seconds and ``("episodes", index, (successes, frames))`` as episodes are
    counted; at the end writes the pickled :class:`EnvRollout` to ``result_path`` and puts
    ``("done", index, None)``, or puts ``("error", index, traceback)``."""
    torch.set_num_threads(1)
    threading.Thread(target=_heartbeat, args=(results, index, heartbeat_s), daemon=True).start()
    try:
        policy, setup = pickle.loads(payload)
        rollout = roll_out_env(
            policy,
            setup,
            env_index,
            seed,
            quota,
            keep_trajectories,
            before_collection=lambda: barrier.wait(START_TIMEOUT_S),
            on_episodes=lambda _, successes, frames: results.put(
                ("episodes", index, (list(successes), frames))
            ),
        )
        with atomic_path(result_path) as tmp:
            tmp.write_bytes(pickle.dumps(rollout))
        results.put(("done", index, None))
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


def _pickled(policy: TensorDictModuleBase, setup: EvalSetup) -> bytes:
    try:
        return pickle.dumps((policy, setup))
    except Exception as err:
        raise TypeError(
            f"evaluate with num_envs > 1 runs a copy of the policy in each worker process, so the policy "
            f"({type(policy).__name__}) and normalizer must be picklable: {err}"
        ) from err


def _arrived(results: mp.Queue) -> list[tuple]:
    """Every message waiting in ``results`` (waiting up to :data:`POLL_S` for the first). All of them, so
    that a worker's latest heartbeat is read before any worker's silence is judged: a parent that was
    off the CPU for a while finds a backlog, and reading one message of it at a time would take the
    workers whose messages are further back for silent."""
    try:
        messages = [results.get(timeout=POLL_S)]
    except queue.Empty:
        return []
    while True:
        try:
            messages.append(results.get_nowait())
        except queue.Empty:
            return messages


def _gather(
    results: mp.Queue,
    processes: Sequence[mp.Process],
    env_indices: Sequence[int],
    seeds: Sequence[int],
    result_paths: Sequence[Path],
    on_episodes: EpisodeProgress | None,
    heartbeat_timeout_s: float,
    deadline_s: float | None,
) -> list[EnvRollout]:
    """One rollout per worker, in worker order; raises :class:`EvaluationWorkerError` on a worker's failure,
    death or silence, or past the deadline. Progress messages go to ``on_episodes`` as they arrive."""
    start = time.monotonic()
    heard: list[float | None] = [None] * len(processes)  # when each worker was last heard from
    done: dict[int, EnvRollout] = {}

    def fail(i: int, what: str) -> EvaluationWorkerError:
        return EvaluationWorkerError(f"evaluation worker for env {env_indices[i]} (seed {seeds[i]}) {what}")

    while len(done) < len(processes):
        messages = _arrived(results)
        now = time.monotonic()
        for kind, index, data in messages:
            heard[index] = now
            if kind == "episodes":
                if on_episodes is not None:
                    on_episodes(env_indices[index], *data)
            elif kind == "error":
                raise fail(index, f"failed:\n{data}")
            elif kind == "done":
                done[index] = pickle.loads(result_paths[index].read_bytes())
        for i, process in enumerate(processes):
            if i in done:
                continue
            if process.exitcode is not None and results.empty():
                raise fail(i, f"exited with code {process.exitcode} without a result")
            if heard[i] is None and now - start > START_TIMEOUT_S:
                raise fail(i, f"sent nothing in the {START_TIMEOUT_S:g} s since it was started")
            if heard[i] is not None and now - heard[i] > heartbeat_timeout_s:
                raise fail(i, f"sent nothing for {now - heard[i]:.0f} s (stopped or hung)")
        if deadline_s is not None and now - start > deadline_s:
            missing = [i for i in range(len(processes)) if i not in done]
            raise fail(missing[0], f"had not finished when the evaluation passed {deadline_s:.0f} s")
    return [done[i] for i in range(len(processes))]


def roll_out_in_workers(
    policy: TensorDictModuleBase,
    setup: EvalSetup,
    seeds: Sequence[int],
    quotas: Sequence[int],
    keep_trajectories: bool,
    on_episodes: EpisodeProgress | None = None,
    env_indices: Sequence[int] | None = None,
) -> list[EnvRollout]:
    """:func:`~dm1.eval.rollout.roll_out_env` for env ``env_indices[i]`` (default ``i``; seed ``seeds[i]``,
    quota ``quotas[i]``) in worker process ``i``; returns the rollouts in that order. ``on_episodes`` is called in this process
    as workers report counted episodes. A worker silent for ``setup.heartbeat_timeout_s`` seconds (from its
    first heartbeat; :data:`START_TIMEOUT_S` before it), a worker
    that dies, or an evaluation longer than ``setup.deadline_s`` (``None``: no limit) raises
    :class:`EvaluationWorkerError` naming the env and its seed; the workers are then terminated.

    Workers are started with the ``spawn`` method, so the policy (and ``setup``) must be picklable and a
    script calling this must guard its entry point with ``if __name__ == "__main__":``.
    """
    env_indices = list(range(len(seeds))) if env_indices is None else list(env_indices)
    payload = _pickled(policy, setup)
    ctx = mp.get_context("spawn")
    results = ctx.Queue()
    barrier = ctx.Barrier(len(seeds))
    scratch = tempfile.TemporaryDirectory(prefix="dm1-eval-")
    result_paths = [Path(scratch.name) / f"env{i}.pkl" for i in range(len(seeds))]
    processes = [
        ctx.Process(
            target=_worker,
            args=(results, barrier, payload, i, env, seed, quota, keep_trajectories, str(path), HEARTBEAT_S),
            name=f"dm1-eval-env{env}",
            daemon=True,
        )
        for i, (env, seed, quota, path) in enumerate(
            zip(env_indices, seeds, quotas, result_paths, strict=True)
        )
    ]
    try:
        with _single_threaded_children():
            for process in processes:
                process.start()
        return _gather(
            results,
            processes,
            env_indices,
            seeds,
            result_paths,
            on_episodes,
            setup.heartbeat_timeout_s,
            setup.deadline_s,
        )
    finally:
        for process in processes:
            if process.pid is not None:
                process.join(timeout=POLL_S)
                if process.is_alive():
                    process.kill()  # SIGKILL: a stopped process does not act on SIGTERM
                    process.join()
        results.close()
        scratch.cleanup()
