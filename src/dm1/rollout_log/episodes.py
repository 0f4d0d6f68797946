"""Write the episodes of :func:`dm1.eval.evaluate` to ``.mcap`` files (one per episode) for Foxglove.

:class:`EpisodeRecorder` is an ``episode_callback`` for :func:`~dm1.eval.evaluate`: it writes the first
``max_episodes`` counted episodes, in completion order, to ``<out_dir>/<prefix>_env<i>_ep<j>.mcap``
(``i`` = env index, ``j`` = the episode's index among that env's episodes) with
:class:`~dm1.rollout_log.EpisodeLogger`. Control step ``t`` of an episode (stamped ``t / 20`` s) carries:

- ``/action``: the executed action ``trajectory["action"][t]``, denormalised with the normaliser's
  ``"action"`` statistics, i.e. what robosuite received (BASIC controller: OSC pose deltas + gripper);
- ``/policy/plan`` (only on the steps where the policy re-planned): the whole chunk
  ``trajectory["action_orig"][t]`` ``[H, A]``, denormalised the same way, and the NFE;
- ``/reward``, ``/success``: ``trajectory["next", "reward" | "success"][t]``, the outcome of that action;
- ``/tf/<frame>``: world poses read from the last history frame of ``trajectory["observation"][t]``
  ``[T_obs, obs_dim]``, denormalised with the ``"observation"`` statistics (:func:`observation_pose_slices`);
- ``/camera/<camera>``: the last history frame of ``trajectory["<camera>_image"][t]`` ``[T_obs, 3, H, W]``
  as ``(H, W, 3)`` uint8 (already upright), for every image key in the trajectory.

Without a normaliser (``normalizer=None`` in :func:`~dm1.eval.evaluate` as well) the env already speaks
robot units and the values are logged as they are.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from dm1.rollout_log.image_encoding import IMAGE_FORMATS
from dm1.rollout_log.mcap_writer import EpisodeLogger, Pose
from dm1.tasks import OBJECT_STATE_KEY, get_task
from dm1.utils.checks import check_range

if TYPE_CHECKING:
    from tensordict import TensorDictBase

    from dm1.data.normalize import MinMaxNormalizer
    from dm1.eval import Episode

__all__ = [
    "EpisodeRecorder",
    "ObservationPoses",
    "observation_pose_slices",
]

_ROBOT_KEY = re.compile(r"^(robot\d+)_(eef_pos|eef_quat|gripper_qpos)$")
_ROBOT_KEY_SIZES = {"eef_pos": 3, "eef_quat": 4, "gripper_qpos": 2}  # Panda: 2 finger joints
_POSITION_SIZE, _QUATERNION_SIZE = 3, 4
_QUAT_NORM_TOL = 1e-2
_COUNTER_KEY = "counter"  # MultiStepActorWrapper's step counter: 1 on the steps where it re-planned
_IMAGE_SUFFIX = "_image"  # dm1.envs.image_key(camera) == f"{camera}_image"


class ObservationPoses(NamedTuple):
    """Where the world poses sit in a task's low-dim ``observation`` vector."""

    obs_dim: int
    """Length of the whole vector (the mode's observation keys concatenated)."""
    frames: dict[str, tuple[slice, slice]]
    """``{frame: (position slice [3], quaternion slice [4])}``: ``robot<k>_eef`` first, then objects."""


def observation_pose_slices(task: str, obs: str = "low_dim") -> ObservationPoses:
    """The pose slices of ``task``'s ``observation`` in observation mode ``obs``, from
    :meth:`dm1.tasks.TaskSpec.observation_keys` and :attr:`~dm1.tasks.TaskSpec.object_state` (e.g. lift:
    ``robot0_eef`` ``[0:3]``/``[3:7]``, ``cube`` ``[9:12]``/``[12:16]``; ``"image"``: the arms only).

    Raises:
        KeyError: unknown task, or a ``low_dim_keys`` entry whose size is not known here.
    """
    spec = get_task(task)
    positions: dict[str, slice] = {}
    quaternions: dict[str, slice] = {}
    offset = 0
    for key in spec.observation_keys(obs):
        if key == OBJECT_STATE_KEY:
            layout = spec.object_state
            for frame, start in layout.poses.items():
                position_start = offset + start
                quaternion_start = position_start + _POSITION_SIZE
                positions[frame] = slice(position_start, quaternion_start)
                quaternions[frame] = slice(quaternion_start, quaternion_start + _QUATERNION_SIZE)
            offset += layout.size
            continue
        match = _ROBOT_KEY.match(key)
        if match is None:
            raise KeyError(f"size of observation key {key!r} of task {task!r} is unknown")
        robot, kind = match.groups()
        size = _ROBOT_KEY_SIZES[kind]
        if kind == "eef_pos":
            positions[f"{robot}_eef"] = slice(offset, offset + size)
        elif kind == "eef_quat":
            quaternions[f"{robot}_eef"] = slice(offset, offset + size)
        offset += size
    if positions.keys() != quaternions.keys():
        raise KeyError(
            f"task {task!r}: frames {sorted(positions.keys() ^ quaternions.keys())} lack pos or quat"
        )
    return ObservationPoses(offset, {frame: (positions[frame], quaternions[frame]) for frame in positions})


def _poses(observation: np.ndarray, layout: ObservationPoses) -> dict[str, Pose]:
    """World poses of one denormalised ``observation`` ``[obs_dim]``; quaternions rescaled to unit norm."""
    poses = {}
    for frame, (position, quaternion) in layout.frames.items():
        quat = observation[quaternion]
        norm = float(np.linalg.norm(quat))
        if abs(norm - 1.0) > _QUAT_NORM_TOL:
            raise ValueError(
                f"quaternion of frame {frame!r} (observation[{quaternion.start}:{quaternion.stop}]) has norm "
                f"{norm:.4f}: the normaliser's 'observation' statistics or the layout do not match the env"
            )
        poses[frame] = (observation[position], quat / norm)
    return poses


class _EpisodeArrays(NamedTuple):
    """One episode of ``T`` steps as numpy arrays in robot units (what :class:`EpisodeRecorder` logs)."""

    observation: np.ndarray  # [T, obs_dim] float64, last history frame
    action: np.ndarray  # [T, A] float64, executed
    plan: np.ndarray  # [T, H, A] float64, the chunk the action came from
    replanned: np.ndarray  # [T] bool, the policy planned ``plan`` at this step
    reward: np.ndarray  # [T] float64
    success: np.ndarray  # [T] bool
    images: dict[str, np.ndarray]  # {camera: [T, H, W, 3] uint8}, last history frame


class EpisodeRecorder:
    """``episode_callback`` for :func:`dm1.eval.evaluate` writing episodes to MCAP (module docstring).

    Args:
        out_dir: directory of the files (created if missing).
        task: the evaluated task (a :data:`dm1.tasks.TASKS` name); selects the pose slices.
        obs: the policy's observation mode (``"low_dim"`` or ``"image"``: proprioception only).
        normalizer: the normaliser given to :func:`~dm1.eval.evaluate` (statistics for ``"observation"``
            and ``"action"``), or ``None`` when the env ran without one.
        method: label stored in the metadata.
        nfe: network function evaluations per plan (``evaluate``'s ``steps``), or ``None`` if unknown.
        max_episodes: episodes to write; later ones are ignored.
        prefix: file name prefix. Defaults to ``task``.
        image_format: ``"png"`` or ``"jpeg"`` (:class:`~dm1.rollout_log.EpisodeLogger`).
        overwrite: replace existing files instead of raising :class:`FileExistsError`.

    Attributes:
        paths: the files written so far, in completion order.

    Metadata (``dm1.user`` record, strings): ``task``, ``method``, ``nfe`` (``"unknown"`` for ``None``),
    ``env_index``, ``episode_index``, ``success`` (``"true"``/``"false"``), ``return``, ``length``.
    """

    def __init__(
        self,
        out_dir: str | os.PathLike[str],
        task: str,
        *,
        obs: str = "low_dim",
        normalizer: MinMaxNormalizer | None = None,
        method: str = "unknown",
        nfe: int | None = None,
        max_episodes: int = 2,
        prefix: str | None = None,
        image_format: str = "png",
        overwrite: bool = False,
    ) -> None:
        # dm1.envs pulls in torchrl; importing it here keeps `import dm1.rollout_log` light.
        from dm1.envs import CONTROL_FREQ
        from dm1.envs.chunking import CHUNK_CACHE_KEY

        check_range("max_episodes", max_episodes, low=1, integer=True)
        check_range("nfe", nfe, low=0, integer=True, none_ok=True)
        if image_format not in IMAGE_FORMATS:
            raise ValueError(f"image_format must be one of {IMAGE_FORMATS}, got {image_format!r}")
        if normalizer is not None:
            missing = {"observation", "action"} - set(normalizer.keys)
            if missing:
                raise ValueError(
                    f"normalizer lacks statistics for {sorted(missing)}; it has {normalizer.keys}"
                )
        self.layout = observation_pose_slices(task, obs)
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.task, self.method, self.nfe = task, method, nfe
        self.normalizer = normalizer
        self.max_episodes = max_episodes
        self.prefix = task if prefix is None else prefix
        self.image_format = image_format
        self.overwrite = overwrite
        self.control_freq = CONTROL_FREQ
        self.chunk_key = CHUNK_CACHE_KEY
        self.paths: list[Path] = []

    @classmethod
    def for_setup(
        cls, out_dir: str | os.PathLike[str], setup, max_episodes: int, nfe: int | None = None
    ) -> EpisodeRecorder:
        """The recorder of an evaluation run with ``setup`` (a :class:`dm1.eval.EvalSetup`: its task,
        observations, normaliser, method label and NFE, or ``nfe`` where the setup leaves the policy's),
        replacing earlier files of the same names (a run rewrites its own logs)."""
        return cls(
            out_dir,
            task=setup.task,
            obs=setup.obs,
            normalizer=setup.normalizer,
            method=setup.method,
            nfe=setup.nfe if setup.nfe is not None else nfe,
            max_episodes=max_episodes,
            overwrite=True,
        )

    def path(self, env_index: int, episode_index: int) -> Path:
        """``<out_dir>/<prefix>_env<env_index>_ep<episode_index>.mcap``."""
        return self.out_dir / f"{self.prefix}_env{env_index}_ep{episode_index}.mcap"

    def __call__(self, episode: Episode) -> None:
        """Write ``episode`` if fewer than ``max_episodes`` were written; its trajectory is required."""
        if len(self.paths) >= self.max_episodes:
            return
        if episode.trajectory is None:
            raise ValueError(
                f"episode {episode.index} of env {episode.env_index} has no trajectory to record"
            )
        arrays = self._arrays(episode.trajectory)
        poses = [_poses(observation, self.layout) for observation in arrays.observation]
        path = self.path(episode.env_index, episode.index)
        metadata = {
            "task": self.task,
            "method": self.method,
            "nfe": "unknown" if self.nfe is None else str(self.nfe),
            "env_index": str(episode.env_index),
            "episode_index": str(episode.index),
            "success": str(episode.success).lower(),
            "return": repr(float(episode.return_)),
            "length": str(episode.length),
        }
        with EpisodeLogger(
            path,
            cameras=tuple(arrays.images),
            control_freq=self.control_freq,
            metadata=metadata,
            image_format=self.image_format,
            overwrite=self.overwrite,
        ) as log:
            for t, replanned in enumerate(arrays.replanned.tolist()):
                log.log_step(
                    t,
                    images={camera: frames[t] for camera, frames in arrays.images.items()},
                    poses=poses[t],
                    action=arrays.action[t],
                    plan=arrays.plan[t] if replanned else None,
                    nfe=self.nfe if replanned else None,
                    reward=arrays.reward[t],
                    success=arrays.success[t],
                )
        self.paths.append(path)

    def _arrays(self, trajectory: TensorDictBase) -> _EpisodeArrays:
        """Per-step numpy arrays of a trajectory ``[T]``, denormalised (module docstring)."""
        keys = [
            "observation",
            "action",
            self.chunk_key,
            _COUNTER_KEY,
            ("next", "reward"),
            ("next", "success"),
        ]
        missing = [key for key in keys if key not in trajectory.keys(include_nested=True)]
        if missing:
            raise KeyError(
                f"episode trajectory lacks {missing}; it has {sorted(map(str, trajectory.keys()))}"
            )
        observation = trajectory["observation"][:, -1]
        if observation.shape[-1] != self.layout.obs_dim:
            raise ValueError(
                f"trajectory 'observation' has {observation.shape[-1]} features, task {self.task!r} has "
                f"{self.layout.obs_dim}"
            )
        action, plan = trajectory["action"], trajectory[self.chunk_key]
        if self.normalizer is not None:
            observation = self.normalizer.denormalize_tensor("observation", observation)
            action = self.normalizer.denormalize_tensor("action", action)
            plan = self.normalizer.denormalize_tensor("action", plan)
        image_keys = sorted(k for k in trajectory.keys() if isinstance(k, str) and k.endswith(_IMAGE_SUFFIX))
        return _EpisodeArrays(
            observation=observation.double().numpy(),
            action=action.double().numpy(),
            plan=plan.double().numpy(),
            replanned=(trajectory[_COUNTER_KEY].reshape(-1) == 1).numpy(),
            reward=trajectory["next", "reward"].reshape(-1).double().numpy(),
            success=trajectory["next", "success"].reshape(-1).numpy(),
            images={
                key[: -len(_IMAGE_SUFFIX)]: trajectory[key][:, -1].permute(0, 2, 3, 1).contiguous().numpy()
                for key in image_keys
            },
        )
