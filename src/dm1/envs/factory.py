"""``make_env``: a dm1 task as a torchrl environment (one process, or a ``ParallelEnv`` of workers).

Pipeline of one environment (all of it runs inside the worker when ``num_envs > 1``)::

    robosuite.make (Panda, BASIC controller, 20 Hz)
      -> RobosuiteGymEnv    float32 "observation" [obs_dim], uint8 "<camera>_image" [3, H, W] upright,
                            terminated at success, truncated at the episode limit, info["success"]
      -> torchrl GymWrapper  + info reader: "success" bool [1]
      -> MinMaxTransform     (only with a normalizer) "observation" to [-1, 1], "action" from [-1, 1]
      -> UnsqueezeTransform + CatFrames(obs_horizon)   history axis T_obs (first frame repeated at reset)
      -> InitTracker ("is_init"), StepCounter ("step_count")

Keys (``*B`` = ``[num_envs]`` for ``num_envs > 1``, empty otherwise):
``"observation"`` float32 ``[*B, T_obs, obs_dim]``, ``"<camera>_image"`` uint8 ``[*B, T_obs, 3, H, W]``,
``"action"`` float32 ``[*B, action_dim]`` (in ``[-1, 1]`` when a normalizer is given), ``"success"``,
``"done"``, ``"terminated"``, ``"truncated"``, ``"is_init"`` bool ``[*B, 1]``, ``"step_count"`` int64
``[*B, 1]``, ``"reward"`` float32 ``[*B, 1]`` (robosuite's sparse reward: 1 at success).

The env steps one control step at a time; action chunks are executed by the policy side
(:func:`dm1.envs.chunking.execute_chunks`).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import torch
from torchrl.data import Binary
from torchrl.envs import (
    CatFrames,
    Compose,
    EnvBase,
    GymWrapper,
    InitTracker,
    ParallelEnv,
    StepCounter,
    TransformedEnv,
    UnsqueezeTransform,
)
from torchrl.envs.gym_like import default_info_dict_reader

from dm1.data.normalize import MinMaxNormalizer
from dm1.envs.normalization import MinMaxTransform
from dm1.envs.robosuite_gym import RobosuiteGymEnv, image_key
from dm1.envs.robosuite_import import resolve_cameras
from dm1.tasks import TaskSpec, get_task
from dm1.utils.checks import check_range

__all__ = ["env_seeds", "make_env"]


def env_seeds(seed: int, num_envs: int) -> list[int]:
    """The seed of each environment of a batch: env ``i`` gets ``seed + i``."""
    return [seed + i for i in range(num_envs)]


def _single_env(
    task: TaskSpec,
    cameras: tuple[str, ...],
    image_size: int,
    max_episode_steps: int,
    seed: int,
    normalizer: MinMaxNormalizer | None,
    obs_horizon: int,
    device: str,
) -> TransformedEnv:
    """One environment with the whole transform pipeline (module docstring)."""
    gym_env = RobosuiteGymEnv(
        task, cameras=cameras, image_size=image_size, max_episode_steps=max_episode_steps, seed=seed
    )
    base = GymWrapper(gym_env, device=device)
    base.set_info_dict_reader(
        default_info_dict_reader(["success"], spec=[Binary(n=1, shape=(1,), dtype=torch.bool)])
    )
    images = [image_key(c) for c in cameras]
    transforms = [MinMaxTransform(normalizer)] if normalizer is not None else []
    transforms.append(UnsqueezeTransform(dim=-2, in_keys=["observation"], out_keys=["observation"]))
    transforms.append(CatFrames(N=obs_horizon, dim=-2, in_keys=["observation"], out_keys=["observation"]))
    if images:
        transforms.append(UnsqueezeTransform(dim=-4, in_keys=images, out_keys=images))
        transforms.append(CatFrames(N=obs_horizon, dim=-4, in_keys=images, out_keys=images))
    transforms += [InitTracker(), StepCounter()]
    return TransformedEnv(base, Compose(*transforms))


def make_env(
    task: str,
    obs: str = "low_dim",
    cameras: Sequence[str] | None = None,
    image_size: int = 84,
    num_envs: int = 1,
    seed: int = 0,
    normalizer: MinMaxNormalizer | None = None,
    obs_horizon: int = 1,
    max_episode_steps: int | None = None,
    device: str = "cpu",
) -> EnvBase:
    """A dm1 task as a torchrl environment (pipeline and keys: module docstring).

    Args:
        task: a name from :data:`dm1.tasks.TASKS`.
        obs: one of :data:`~dm1.envs.robosuite_import.OBS_MODES` (``"image"`` adds camera images).
        cameras: cameras for ``obs="image"`` (default: the task's first camera).
        image_size: image height and width.
        num_envs: 1 gives a plain env with batch size ``[]``; more gives a ``ParallelEnv`` of worker
            processes with batch size ``[num_envs]``.
        seed: env ``i`` is seeded with ``seed + i`` (:func:`env_seeds`): its first reset, and hence its
            whole episode sequence, is reproducible.
        normalizer: statistics for ``"observation"`` and ``"action"``; observations reach the policy
            normalised and the policy's actions are denormalised before robosuite sees them.
        obs_horizon: history length ``T_obs`` of the observation keys.
        max_episode_steps: episode limit in control steps (default: the task's robomimic rollout horizon).
        device: torchrl device of the env's tensors.
    """
    spec = get_task(task)
    resolved = resolve_cameras(spec, obs, cameras)
    max_episode_steps = spec.max_episode_steps if max_episode_steps is None else max_episode_steps
    for name, value in dict(
        image_size=image_size, num_envs=num_envs, obs_horizon=obs_horizon, max_episode_steps=max_episode_steps
    ).items():
        check_range(name, value, low=1)
    build = functools.partial(
        _single_env,
        spec,
        resolved,
        image_size,
        max_episode_steps,
        normalizer=normalizer,
        obs_horizon=obs_horizon,
        device=device,
    )
    if num_envs == 1:
        return build(seed=seed)
    # use_buffers=False: with shared buffers the parent spin-polls the workers' done flags, which takes a
    # whole core from the workers on a 2-core machine; without them it blocks on the pipes.
    return ParallelEnv(
        num_envs,
        [functools.partial(build, seed=s) for s in env_seeds(seed, num_envs)],
        device=device,
        use_buffers=False,
    )
