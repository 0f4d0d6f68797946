"""Write demonstrations as a robomimic HDF5 file, atomically.

Layout (``N`` = steps of one demo)::

    data/                       attrs: total (sum of num_samples), env_args (JSON string)
      demo_<i>/                 attrs: num_samples, model_file (MJCF string), seed (scene seed)
        actions    (N, A) float64      rewards (N,) float64      dones (N,) int64
        states     (N, D) float64
        executed_actions (N, A) float64   only with action noise: what the env ran (``actions``: the labels)
        obs/<key>       (N, ...)       next_obs/<key> (N, ...)   (images: uint8 (N, H, W, 3))
    mask/train, mask/valid      arrays of demo names as bytes (``b"demo_0"``...)

The file is built under a temporary name in the target's directory and moved into place with
``os.replace`` on success; on any exception (KeyboardInterrupt included) the temporary file is deleted.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import h5py
import numpy as np

from dm1.experts.rollout import ExpertEpisode
from dm1.utils.atomic import atomic_path
from dm1.utils.checks import check_range

__all__ = ["RobomimicWriter", "split_masks"]


def split_masks(names: list[str], valid_fraction: float, seed: int) -> tuple[list[str], list[str]]:
    """A seeded ``(train, valid)`` split of ``names``; valid gets ``round(valid_fraction * n)`` names,
    at least one when ``valid_fraction > 0`` and there are two or more names."""
    check_range("valid_fraction", valid_fraction, low=0, high=1, high_inclusive=False)
    count = round(valid_fraction * len(names))
    if valid_fraction > 0 and len(names) >= 2:
        count = max(count, 1)
    order = np.random.default_rng(seed).permutation(len(names))
    valid = set(order[:count].tolist())
    return [n for i, n in enumerate(names) if i not in valid], [n for i, n in enumerate(names) if i in valid]


class RobomimicWriter:
    """Context manager that appends episodes to ``path`` and commits the file on a clean exit.

    Args:
        path: destination ``.hdf5`` path (its directory is created if missing).
        env_args: robomimic ``env_args`` dict (stored as a JSON string).
        valid_fraction: share of demos in ``mask/valid``.
        split_seed: seed of the train/valid split.

    Example::

        with RobomimicWriter("data/lift.hdf5", env_args) as writer:
            writer.add(episode)
    """

    def __init__(
        self, path: str | os.PathLike, env_args: dict, valid_fraction: float = 0.1, split_seed: int = 0
    ):
        self.path = Path(path)
        self.env_args = env_args
        self.valid_fraction = valid_fraction
        self.split_seed = split_seed
        self.names: list[str] = []
        self.total = 0
        self._file: h5py.File | None = None
        self._atomic = None

    def __enter__(self) -> RobomimicWriter:
        self._atomic = atomic_path(self.path)
        self._file = h5py.File(self._atomic.__enter__(), "w")
        self._file.create_group("data")
        return self

    def add(self, episode: ExpertEpisode) -> str:
        """Append ``episode`` as the next ``demo_<i>``; returns its name."""
        if self._file is None:
            raise RuntimeError("RobomimicWriter.add outside its `with` block")
        name = f"demo_{len(self.names)}"
        group = self._file["data"].create_group(name)
        group.attrs["num_samples"] = episode.num_samples
        group.attrs["model_file"] = episode.model_file
        group.attrs["seed"] = episode.seed
        for key in ("actions", "rewards", "dones", "states"):
            group.create_dataset(key, data=getattr(episode, key))
        if not np.array_equal(episode.executed_actions, episode.actions):  # noise-injected demonstrations
            group.create_dataset("executed_actions", data=episode.executed_actions)
        for key, frames in episode.obs.items():
            compression = "gzip" if frames.dtype == np.uint8 else None
            group.create_dataset(f"obs/{key}", data=frames[:-1], compression=compression)
            group.create_dataset(f"next_obs/{key}", data=frames[1:], compression=compression)
        self.names.append(name)
        self.total += episode.num_samples
        return name

    def __exit__(self, exc_type, exc, tb) -> bool:
        try:
            if exc_type is None:
                data = self._file["data"]
                data.attrs["total"] = self.total
                data.attrs["env_args"] = json.dumps(self.env_args)
                train, valid = split_masks(self.names, self.valid_fraction, self.split_seed)
                self._file.create_dataset("mask/train", data=np.array(train, dtype="S"))
                self._file.create_dataset("mask/valid", data=np.array(valid, dtype="S"))
            self._file.close()
        finally:
            self._file = None
            # renames the finished file into place, or (exception) removes it
            self._atomic.__exit__(exc_type, exc, tb)
        return False
