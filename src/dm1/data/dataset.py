"""robomimic demonstrations as normalised step tensors and a torchrl replay buffer of chunk batches.

A batch (from ``dataset.replay_buffer(...).sample()`` or ``dataset[index]``) is a TensorDict ``[B]``:

- ``observation`` float32 ``[B, obs_horizon, obs_dim]``: the low-dim keys concatenated in order, min-max
  normalised to ``[-1, 1]``; history before a demo's start repeats its first frame;
- ``<camera>_image`` uint8 ``[B, obs_horizon, 3, H, W]`` for each requested image key (channel-first);
- ``action`` float32 ``[B, chunk_len, action_dim]`` normalised to ``[-1, 1]``, starting at the current step;
  past the demo's end the last action is repeated;
- ``action_mask`` bool ``[B, chunk_len]``: True for real steps, False for that padding;
- ``episode`` int64 ``[B]``: index into :attr:`RobomimicDataset.demo_names`;
- ``index`` int64 ``[B]`` (replay buffer only): the chunk's start step in the concatenated demos.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from torch import Tensor
from torchrl.data import RandomSampler, SamplerWithoutReplacement, TensorDictReplayBuffer, TensorStorage

from dm1.data.chunks import GatherChunks, chunk_indices
from dm1.data.errors import DatasetError
from dm1.data.normalize import MinMaxNormalizer
from dm1.data.robomimic_file import Demo, RobomimicFile, file_obs_key, open_demonstrations
from dm1.tasks import TASKS
from dm1.utils.checks import check_range
from dm1.utils.digest import tensor_digest

__all__ = ["RobomimicDataset", "task_for_env"]


#: ``RobomimicDataset(normalization=...)`` choices
NORMALIZATIONS = ("minmax", "quantile")
#: bounds of ``normalization="quantile"``: this quantile and its complement
ROBUST_QUANTILE = 0.005
#: outlier check (``normalization="minmax"``): a value more than ``OUTLIER_WIDTHS`` times the width of its
#: feature's central range ``[q, 1 - q]`` (q = ``OUTLIER_QUANTILE``, at least 3 / steps so that a few outliers
#: never set the range of a small file; width at least ``OUTLIER_MIN_WIDTH``)
#: outside that range is refused. The scripted Lift/Can/Square demonstrations reach at most 0.4 widths.
OUTLIER_QUANTILE = 0.001
OUTLIER_WIDTHS = 10.0
OUTLIER_MIN_WIDTH = 0.1
#: the action space of every dm1 task (robosuite's controllers take each action entry in [-1, 1])
ACTION_BOUNDS = (-1.0, 1.0)
#: how far past :data:`ACTION_BOUNDS` an action may lie (float rounding of files written elsewhere)
ACTION_BOUND_TOL = 1e-6
#: how far from 1 the norm of a quaternion key (a name ending in ``quat``) may be
QUAT_NORM_TOL = 1e-3


def task_for_env(env_name: str | None) -> str | None:
    """dm1's task name (key of :data:`dm1.tasks.TASKS`) for robosuite environment ``env_name``, or None."""
    return next((name for name, spec in TASKS.items() if spec.env_name == env_name), None)


class RobomimicDataset:
    """The demos of one robomimic HDF5 file or LeRobotDataset v3 folder, in memory, normalised, with their
    chunk index records.

    Args:
        path: the HDF5 file (robomimic ``low_dim`` or ``image`` layout, or one written by ``dm1.experts``),
            or a LeRobotDataset v3.0 folder (:class:`~dm1.data.lerobot_folder.LeRobotFolder`: episodes as
            demos, dm1's keys from the features' names, ``observation.images.<camera>`` as
            ``<camera>_image``).
        obs_keys: low-dim observation keys concatenated, in this order, into ``observation``. robosuite's
            ``object-state`` may be given for the file's ``object``. Default: the task's
            :attr:`~dm1.tasks.TaskSpec.low_dim_keys` when ``env_args.env_name`` names a dm1 task; a file
            without ``env_args``, or of another environment, needs them named (the order decides what
            the policy sees, so it is never guessed).
        image_keys: image observation keys (``"agentview_image"``...) to return as uint8 ``[3, H, W]``.
        chunk_len: action chunk length (>= 1).
        obs_horizon: observation history length (>= 1).
        split: ``None`` for all demos, or the name of a mask in the file (``"train"``, ``"valid"``...).
        normalizer: a :class:`~dm1.data.normalize.MinMaxNormalizer` with ``observation`` and ``action`` statistics
            (e.g. the training set's, for a validation set). Default: fitted on the training demos, i.e. the
            file's ``mask/train`` when ``split`` is given and the file has one, else the selected demos.
        normalization: how a fitted normaliser takes its bounds: ``"minmax"`` (default) the minimum and
            maximum, after refusing values far outside the rest of the data (:data:`OUTLIER_WIDTHS`; a
            single 1e6 would otherwise squash a feature to a point); ``"quantile"`` the 0.5% and 99.5%
            quantiles, robust to a few outliers (values beyond map outside ``[-1, 1]``).
        clip_actions: a file of a dm1 task whose actions leave the task's action space
            (:data:`ACTION_BOUNDS`) is refused, naming the demo, step and value; ``True`` clips them to it
            instead, with a warning that counts them.
        allow_outside_links: read data the file only points to (HDF5 external links, virtual datasets
            with sources in other files, a folder's symbolic links out of it); refused by default.

    Every file is also checked for what shapes cannot show: a low-dim key named ``*quat`` must hold unit
    quaternions (width 4, norm within :data:`QUAT_NORM_TOL` of 1), so that, e.g., swapped position and
    quaternion datasets are refused; the file's masks must be non-empty and ``train``/``valid`` disjoint.

    Attributes:
        normalizer: the :class:`~dm1.data.normalize.MinMaxNormalizer` (keys ``observation``, ``action``).
        meta: plain dict for checkpoints: ``obs_keys``, ``obs_key_dims``, ``image_keys``, ``image_shapes``
            (``{key: [3, H, W]}``), ``obs_dim``, ``action_dim``, ``chunk_len``, ``obs_horizon``, ``task``,
            ``env_name``, ``split``.
        env_args: the file's parsed ``env_args`` (``None`` if absent).
        demo_names: the loaded demos, in order; ``episode`` indexes this list.
        frames: TensorDict ``[num_steps]``: normalised ``observation``/``action`` and channel-first images of
            every step, demos back to back.
        chunks: TensorDict ``[num_steps]`` of index records (see :func:`~dm1.data.chunks.chunk_indices`).

    Raises:
        DatasetError: the file is missing, unreadable or malformed, or lacks a requested key or split.
        ValueError: invalid arguments (chunk_len or obs_horizon < 1, duplicate keys, normalizer of the wrong shape).
    """

    def __init__(
        self,
        path: str | Path,
        obs_keys: Sequence[str] | None = None,
        image_keys: Sequence[str] = (),
        chunk_len: int = 4,
        obs_horizon: int = 1,
        split: str | None = None,
        normalizer: MinMaxNormalizer | None = None,
        normalization: str = "minmax",
        clip_actions: bool = False,
        allow_outside_links: bool = False,
    ) -> None:
        check_range("chunk_len", chunk_len, low=1, integer=True)
        check_range("obs_horizon", obs_horizon, low=1, integer=True)
        if normalization not in NORMALIZATIONS:
            raise ValueError(f"normalization must be one of {NORMALIZATIONS}, got {normalization!r}")
        image_keys = list(image_keys)
        self.path = Path(path)
        with open_demonstrations(path, allow_outside_links) as file:
            task = task_for_env(file.env_name)
            low_dim_keys = _low_dim_keys(file, obs_keys, task)
            _check_unique([*low_dim_keys, *image_keys])
            self.demo_names = _split_demos(file, split)

            def read(names: Sequence[str], images: Sequence[str]) -> list[Demo]:
                demos = file.read_demos(names, low_dim_keys, images)
                _check_quaternions(file.path, demos, low_dim_keys)
                if task is not None:  # the action space is known
                    _check_action_bounds(file.path, demos, clip_actions)
                return demos

            demos = read(self.demo_names, image_keys)
            if normalizer is None:
                if normalization == "minmax":
                    _check_outliers(file.path, demos, low_dim_keys)
                normalizer = _fit_normalizer(file, demos, low_dim_keys, read, split, normalization)
            self.env_args = file.env_args
        shapes = demos[0].feature_shapes()
        self.meta = {
            "obs_keys": low_dim_keys,
            "obs_key_dims": {key: shapes[key][0] for key in low_dim_keys},
            "image_keys": image_keys,
            "image_shapes": {key: [shapes[key][2], *shapes[key][:2]] for key in image_keys},
            "obs_dim": sum(shapes[key][0] for key in low_dim_keys),
            "action_dim": shapes["actions"][0],
            "chunk_len": chunk_len,
            "obs_horizon": obs_horizon,
            "task": task,
            "env_name": file.env_name,
            "split": split,
        }
        normalizer.check_shapes(observation=(self.meta["obs_dim"],), action=(self.meta["action_dim"],))
        self.normalizer = normalizer
        self.frames = _frames(demos, low_dim_keys, image_keys, normalizer)
        self.chunks = chunk_indices(torch.tensor([len(d) for d in demos]), chunk_len, obs_horizon)
        self._gather = GatherChunks(self.frames)

    def fingerprint(self) -> dict:
        """What identifies the training data: the file's name and size, the demos loaded, and a SHA-256 of
        the normalised step tensors (observations, images, actions) the replay buffer samples from.
        Stored in checkpoints, so that a resume on other data is refused."""
        return {
            "file": self.path.name,
            "bytes": _size(self.path),
            "demos": len(self.demo_names),
            "sha256": tensor_digest(self.frames.to_dict()),
        }

    def __len__(self) -> int:
        """Number of chunks, i.e. of steps over all loaded demos."""
        return len(self.chunks)

    def __getitem__(self, index: int | slice | Tensor) -> TensorDict:
        """The batch of the chunks at ``index`` (deterministic; e.g. for validation sweeps)."""
        return self._gather(self.chunks[index])

    def replay_buffer(
        self,
        batch_size: int,
        seed: int | None = None,
        device: torch.device | str | None = None,
        replacement: bool = True,
    ) -> TensorDictReplayBuffer:
        """A torchrl replay buffer over the chunk records whose ``.sample()`` returns a batch (module doc).

        Args:
            batch_size: samples per ``.sample()``.
            seed: seeds the buffer's own ``torch.Generator``, making the sequence of batches reproducible;
                ``None`` uses torch's global generator.
            device: where the step tensors live and batches are gathered (e.g. ``"cuda"``); default CPU.
            replacement: ``True`` samples uniformly with replacement (:class:`~torchrl.data.RandomSampler`),
                ``False`` sweeps shuffled epochs (:class:`~torchrl.data.SamplerWithoutReplacement`).
        """
        frames = self.frames if device is None else self.frames.to(device)
        return TensorDictReplayBuffer(
            storage=TensorStorage(self.chunks),
            sampler=RandomSampler() if replacement else SamplerWithoutReplacement(),
            batch_size=batch_size,
            generator=None if seed is None else torch.Generator().manual_seed(seed),
            transform=GatherChunks(frames),
        )


def _size(path: Path) -> int:
    """Bytes of a file, or of every file under a folder (a LeRobotDataset)."""
    if path.is_dir():
        return sum(f.stat().st_size for f in sorted(path.rglob("*")) if f.is_file())
    return path.stat().st_size


def _low_dim_keys(file: RobomimicFile, obs_keys: Sequence[str] | None, task: str | None) -> list[str]:
    if obs_keys is not None:
        return [file_obs_key(key) for key in obs_keys]
    if task is not None:
        return [file_obs_key(key) for key in TASKS[task].low_dim_keys]
    found = "has no 'env_args'" if file.env_args is None else f"is of env {file.env_name!r}, not a dm1 task"
    keys = file.available_obs_keys()[0]
    raise DatasetError(
        f"{file.path}: the file {found}, so its observation keys and their order are unknown; name them "
        f"with obs_keys=[...] (low-dim keys in the file: {keys})"
    )


def _check_unique(keys: Sequence[str]) -> None:
    duplicates = sorted({key for key in keys if keys.count(key) > 1})
    if duplicates:
        raise ValueError(f"observation keys requested more than once: {duplicates}")


def _split_demos(file: RobomimicFile, split: str | None) -> list[str]:
    if split is None:
        return file.demo_names
    if split not in file.masks:
        raise DatasetError(
            f"{file.path}: no split {split!r} ('mask/{split}'); available: {sorted(file.masks)}"
        )
    if not file.masks[split]:
        raise DatasetError(f"{file.path}: split 'mask/{split}' is empty")
    return file.masks[split]


def _check_quaternions(path: Path, demos: Sequence[Demo], low_dim_keys: Sequence[str]) -> None:
    """:class:`DatasetError` naming the demo, key and step of the first non-unit quaternion of a key
    named ``*quat`` (module doc of :class:`RobomimicDataset`)."""
    for key in [key for key in low_dim_keys if key.endswith("quat")]:
        for demo in demos:
            quats = demo.low_dim[key]
            if quats.shape[1] != 4:
                raise DatasetError(
                    f"{path}: 'data/{demo.name}/obs/{key}' must hold quaternions [N, 4], got width "
                    f"{quats.shape[1]} (are two observation datasets swapped?)"
                )
            error = np.abs(np.linalg.norm(quats.astype(np.float64), axis=1) - 1.0)
            if error.max() > QUAT_NORM_TOL:
                step = int(error.argmax())
                raise DatasetError(
                    f"{path}: 'data/{demo.name}/obs/{key}'[{step}] has norm "
                    f"{np.linalg.norm(quats[step]):.6g}, not a unit quaternion"
                )


def _check_action_bounds(path: Path, demos: Sequence[Demo], clip: bool) -> None:
    """Refuse (or, with ``clip``, clip in place with a warning) actions outside :data:`ACTION_BOUNDS`."""
    low, high = ACTION_BOUNDS
    outside = 0
    for demo in demos:
        bad = (demo.actions < low - ACTION_BOUND_TOL) | (demo.actions > high + ACTION_BOUND_TOL)
        if not bad.any():
            continue
        if not clip:
            step, dim = (int(i) for i in np.argwhere(bad)[0])
            raise DatasetError(
                f"{path}: 'data/{demo.name}/actions'[{step}, {dim}] = {demo.actions[step, dim]:.6g} lies "
                f"outside the action space [{low:g}, {high:g}] ({int(bad.sum())} entries of this demo); "
                "fix the file, or load with clip_actions=True"
            )
        outside += int(bad.sum())
        np.clip(demo.actions, low, high, out=demo.actions)
    if outside:
        warnings.warn(
            f"{path}: clipped {outside} action entries to the action space [{low:g}, {high:g}]",
            stacklevel=3,
        )


def _check_outliers(path: Path, demos: Sequence[Demo], low_dim_keys: Sequence[str]) -> None:
    """:class:`DatasetError` naming the demo, key and value of the first entry more than
    :data:`OUTLIER_WIDTHS` widths outside its feature's central range (module constants)."""
    arrays = {"actions": [demo.actions for demo in demos]}
    arrays |= {key: [demo.low_dim[key] for demo in demos] for key in low_dim_keys}
    for key, per_demo in arrays.items():
        values = np.concatenate(per_demo)
        if not values.size:
            continue
        q = min(max(OUTLIER_QUANTILE, 3 / len(values)), 0.25)  # small files: leave out at least 3 values
        low, high = np.quantile(values, q, axis=0), np.quantile(values, 1 - q, axis=0)
        width = np.maximum(high - low, OUTLIER_MIN_WIDTH)
        for demo, array in zip(demos, per_demo, strict=True):
            excess = np.maximum(low - array, array - high) / width
            if excess.max(initial=0.0) > OUTLIER_WIDTHS:
                step, feature = np.unravel_index(int(excess.argmax()), excess.shape)
                raise DatasetError(
                    f"{path}: 'data/{demo.name}' {key}[{step}, {feature}] = {array[step, feature]:.6g} lies "
                    f"{excess.max():.0f} widths outside the rest of the data ([{low[feature]:.4g}, "
                    f"{high[feature]:.4g}]); fix the demo, or load with normalization='quantile'"
                )


def _fit_normalizer(
    file: RobomimicFile,
    demos: list[Demo],
    low_dim_keys: list[str],
    read: Callable[[Sequence[str], Sequence[str]], list[Demo]],
    split: str | None,
    normalization: str,
) -> MinMaxNormalizer:
    """Min-max statistics over the training demos: ``mask/train`` when ``split`` is given and the file has
    that mask (demos not yet read are read, and checked, by ``read(names, image_keys)``, without
    images), else ``demos``."""
    if split is not None and "train" in file.masks:
        loaded = {demo.name: demo for demo in demos}
        missing = [name for name in file.masks["train"] if name not in loaded]
        extra = read(missing, ()) if missing else []
        file.check_same_shapes([*demos, *extra])
        loaded.update((demo.name, demo) for demo in extra)
        demos = [loaded[name] for name in file.masks["train"]]
    return MinMaxNormalizer.from_data(
        {
            "observation": torch.from_numpy(_concat_low_dim(demos, low_dim_keys)),
            "action": torch.from_numpy(np.concatenate([demo.actions for demo in demos])),
        },
        quantile=ROBUST_QUANTILE if normalization == "quantile" else 0.0,
    )


def _concat_low_dim(demos: Sequence[Demo], low_dim_keys: Sequence[str]) -> np.ndarray:
    """float32 ``[num_steps, obs_dim]``: each demo's keys side by side, demos back to back."""
    return np.concatenate(
        [np.concatenate([demo.low_dim[key] for key in low_dim_keys], axis=1) for demo in demos]
        if low_dim_keys
        else [np.zeros((len(demo), 0), np.float32) for demo in demos]
    )


def _frames(
    demos: Sequence[Demo],
    low_dim_keys: Sequence[str],
    image_keys: Sequence[str],
    normalizer: MinMaxNormalizer,
) -> TensorDict:
    """Per-step TensorDict ``[num_steps]``: normalised ``observation``/``action``, images ``[3, H, W]``."""
    observation = torch.from_numpy(_concat_low_dim(demos, low_dim_keys))
    action = torch.from_numpy(np.concatenate([demo.actions for demo in demos]))
    frames = {
        "observation": normalizer.normalize_tensor("observation", observation),
        "action": normalizer.normalize_tensor("action", action),
    }
    for key in image_keys:
        images = torch.from_numpy(np.concatenate([demo.images[key] for demo in demos]))
        frames[key] = images.permute(0, 3, 1, 2).contiguous()
    return TensorDict(frames, batch_size=[len(action)], device="cpu")
