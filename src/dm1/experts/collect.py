"""Collect successful expert demonstrations in parallel and write them to one robomimic file.

Episode ``i`` of a run seeded ``seed`` uses scene seed ``demo_seed(seed, i)``. Episodes are attempted in
order ``i = 0, 1, ...`` until ``episodes`` successes (or ``max_attempts``); results are consumed in
episode order, so the file does not depend on the number of workers. Each worker process (``spawn``
start method) builds its own environment and expert once; only the parent writes the file.

Image demonstrations are the low-dim ones with their cameras rendered from the recorded states afterwards
(:func:`~dm1.data.render_demos.render_demos`, the renderer the evaluation env observes through): nothing
is drawn while the expert runs.
"""

from __future__ import annotations

import multiprocessing as mp
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

from tqdm import tqdm

from dm1.experts.config import ExpertConfig
from dm1.experts.envs import env_args, make_expert_env
from dm1.experts.registry import make_expert
from dm1.experts.rollout import ExpertEpisode, run_episode
from dm1.experts.seeds import EPISODES_PER_BASE, demo_seed
from dm1.experts.writer import RobomimicWriter
from dm1.tasks import get_task
from dm1.utils.checks import check_range

__all__ = ["CollectResult", "CollectSpec", "collect", "iter_episodes"]


@dataclass(frozen=True)
class CollectSpec:
    """What to roll out.

    Attributes:
        task: dm1 task name.
        obs: ``"low_dim"`` or ``"image"``.
        cameras: cameras rendered for ``obs="image"``.
        image_size: image height = width, pixels.
        config: expert knobs.
    """

    task: str
    obs: str = "low_dim"
    cameras: tuple[str, ...] = ()
    image_size: int = 84
    config: ExpertConfig = field(default_factory=ExpertConfig)

    def env_args(self) -> dict:
        """robomimic ``env_args`` for this spec (also validates task, obs mode and cameras)."""
        return env_args(self.task, self.obs, self.cameras, self.image_size)

    def obs_keys(self) -> tuple[str, ...]:
        """robosuite observation keys the expert's episodes keep (low-dim; images are rendered after)."""
        return get_task(self.task).low_dim_keys


@dataclass(frozen=True)
class CollectResult:
    """Outcome of :func:`collect`: ``written`` demos out of ``attempts`` episodes, and their lengths."""

    written: int
    attempts: int
    lengths: tuple[int, ...]

    @property
    def success_rate(self) -> float:
        """``written / attempts``."""
        return self.written / self.attempts if self.attempts else 0.0


class _Roller:
    """One environment + expert, reused across episodes (one per worker process)."""

    def __init__(self, spec: CollectSpec) -> None:
        self.spec = spec
        self.env = make_expert_env(spec.task)
        self.expert = make_expert(spec.task, self.env, spec.config)
        self.keys = spec.obs_keys()

    def __call__(self, seed: int) -> ExpertEpisode:
        config = self.spec.config
        return run_episode(
            self.env, self.expert, seed, self.keys, config.steps_after_success, config.action_noise
        )


_WORKER: _Roller | None = None


def _init_worker(spec: CollectSpec) -> None:
    global _WORKER
    _WORKER = _Roller(spec)


def _run_in_worker(seed: int) -> ExpertEpisode:
    return _WORKER(seed)


def iter_episodes(spec: CollectSpec, seeds: list[int], workers: int = 1) -> Iterator[ExpertEpisode]:
    """Roll out one episode per scene seed, yielding them in the order of ``seeds``.

    ``workers == 1`` runs in this process; more start that many ``spawn`` processes, stopped when the
    iterator is closed or exhausted.
    """
    check_range("workers", workers, low=1)
    if workers == 1:
        roller = _Roller(spec)
        yield from (roller(seed) for seed in seeds)
        return
    pool = mp.get_context("spawn").Pool(workers, initializer=_init_worker, initargs=(spec,))
    try:
        yield from pool.imap(_run_in_worker, seeds)
    finally:
        pool.terminate()
        pool.join()


def collect(
    spec: CollectSpec,
    episodes: int,
    out: str | Path,
    seed: int = 0,
    workers: int = 1,
    max_attempts: int | None = None,
    valid_fraction: float = 0.1,
    progress: bool = True,
) -> CollectResult:
    """Write ``episodes`` successful demonstrations of ``spec`` to ``out`` (robomimic HDF5).

    Args:
        spec: task, observations and knobs.
        episodes: number of successful demos to write, >= 1.
        out: destination file; written atomically (nothing is left behind on an error).
        seed: base seed of :func:`~dm1.experts.seeds.demo_seed`.
        workers: processes rolling out episodes.
        max_attempts: episodes tried at most; defaults to ``2 * episodes + 10``. Fewer successes than
            ``episodes`` raise ``RuntimeError`` (and write nothing).
        valid_fraction: share of demos in ``mask/valid``.
        progress: show a tqdm bar.
    """
    check_range("episodes", episodes, low=1)
    if spec.obs == "image":
        rollouts = {"seed": seed, "max_attempts": max_attempts, "valid_fraction": valid_fraction}
        return _collect_then_render(spec, episodes, Path(out), workers, progress, **rollouts)
    max_attempts = max_attempts or 2 * episodes + 10
    if max_attempts > EPISODES_PER_BASE:
        raise ValueError(f"at most {EPISODES_PER_BASE} attempts per base seed, got {max_attempts}")
    seeds = [demo_seed(seed, i) for i in range(max_attempts)]
    lengths, attempts = [], 0
    bar = tqdm(total=episodes, desc=f"{spec.task} demos", unit="demo", disable=not progress)
    with RobomimicWriter(out, spec.env_args(), valid_fraction, split_seed=seed) as writer:
        rollouts = iter_episodes(spec, seeds, workers)
        try:
            for episode in rollouts:
                attempts += 1
                if episode.success:
                    writer.add(episode)
                    lengths.append(episode.num_samples)
                    bar.update(1)
                bar.set_postfix(attempts=attempts)
                if len(lengths) == episodes:
                    break
        finally:
            rollouts.close()
            bar.close()
        if len(lengths) < episodes:
            raise RuntimeError(f"only {len(lengths)} successes in {attempts} attempts ({episodes} wanted)")
    return CollectResult(len(lengths), attempts, tuple(lengths))


def _collect_then_render(
    spec: CollectSpec, episodes: int, out: Path, workers: int, progress: bool, **rollouts
) -> CollectResult:
    """:func:`collect` of an image ``spec``: the low-dim demonstrations in a temporary folder beside
    ``out``, then their cameras rendered into ``out``."""
    from dm1.data.render_demos import render_demos

    cameras = spec.env_args()["env_kwargs"]["camera_names"]  # validated before the rollouts
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out.parent, prefix=f".{out.name}.") as folder:
        low_dim = Path(folder) / "low_dim.hdf5"
        low_dim_spec = replace(spec, obs="low_dim", cameras=())
        result = collect(low_dim_spec, episodes, low_dim, workers=workers, progress=progress, **rollouts)
        render_demos(low_dim, out, cameras, spec.image_size, workers=workers, progress=progress)
    return result
