"""A robosuite task as a gymnasium environment that speaks dm1's observation conventions.

robosuite's own ``GymWrapper`` cannot seed resets (its ``reset(seed=...)`` only calls
``np.random.seed``, which robosuite's generator ignores), returns float64 observations and images upside
down, and reports neither success nor truncation. :class:`RobosuiteGymEnv` fixes all of that:

- observation ``"observation"``: float32 ``[obs_dim]``, the keys of the observation mode concatenated in
  order (:meth:`~dm1.tasks.TaskSpec.observation_keys`: with cameras, the arms' proprioception only);
- observation ``"<camera>_image"``: uint8 ``[3, H, W]`` (channels first), upright, drawn by
  :class:`~dm1.envs.camera.CameraRenderer` (the renderer the demonstrations' images come from, not
  robosuite's own camera observations);
- ``terminated`` is ``True`` at success (robomimic's evaluation stops there), ``truncated`` at the
  episode limit; ``info["success"]`` is a numpy bool from ``env._check_success()``;
- ``reset(seed=s)`` reseeds robosuite's generator in place, so the episode sequence after it is a
  function of ``s`` only; the construction seed applies to the first reset.
"""

from __future__ import annotations

from collections.abc import Sequence

import gymnasium as gym
import numpy as np

from dm1.envs.camera import CameraRenderer
from dm1.envs.robosuite_import import CONTROL_FREQ, make_robosuite, reseed
from dm1.tasks import TaskSpec

__all__ = ["CONTROL_FREQ", "RobosuiteGymEnv", "image_key"]


def image_key(camera: str) -> str:
    """The observation key of ``camera``'s image: ``"<camera>_image"``."""
    return f"{camera}_image"


class RobosuiteGymEnv(gym.Env):
    """One robosuite task with Panda arms and the ``BASIC`` composite controller (OSC pose, deltas).

    Args:
        task: the task to build.
        cameras: cameras rendered into ``"<camera>_image"``; empty for low-dim observations only.
        image_size: image height and width in pixels.
        max_episode_steps: episode length limit in control steps.
        seed: seed of the first reset: the episodes after construction are those after
            ``reset(seed=seed)``.
    """

    metadata = {"render_modes": []}  # noqa: RUF012 (gymnasium's class attribute)

    def __init__(
        self,
        task: TaskSpec,
        cameras: Sequence[str] = (),
        image_size: int = 84,
        max_episode_steps: int = 400,
        seed: int = 0,
    ) -> None:
        self.task = task
        self.cameras = tuple(cameras)
        self.image_size = image_size
        self._keys = task.observation_keys("image" if self.cameras else "low_dim")
        self._env = make_robosuite(task, (), image_size, max_episode_steps, seed=seed)
        self._renderer: CameraRenderer | None = None
        self._pending_seed: int | None = seed
        obs = self._observation(self._env.reset())
        spaces = {"observation": gym.spaces.Box(-np.inf, np.inf, obs["observation"].shape, np.float32)}
        for camera in self.cameras:
            spaces[image_key(camera)] = gym.spaces.Box(0, 255, (3, image_size, image_size), np.uint8)
        self.observation_space = gym.spaces.Dict(spaces)
        low, high = self._env.action_spec
        self.action_space = gym.spaces.Box(low.astype(np.float32), high.astype(np.float32))

    @property
    def robosuite_env(self):
        """The wrapped robosuite environment."""
        return self._env

    def _images(self) -> dict[str, np.ndarray]:
        model = self._env.sim.model._model
        if self._renderer is None or self._renderer.model is not model:  # a reset reloads the model
            self.close_renderer()
            self._renderer = CameraRenderer(model, self.cameras, self.image_size)
        images = self._renderer.render(self._env.sim.get_state().flatten())
        return {image_key(c): np.ascontiguousarray(image.transpose(2, 0, 1)) for c, image in images.items()}

    def _observation(self, raw: dict) -> dict[str, np.ndarray]:
        state = np.concatenate([np.asarray(raw[key], dtype=np.float32).ravel() for key in self._keys])
        return {"observation": state, **(self._images() if self.cameras else {})}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is None:
            seed, self._pending_seed = self._pending_seed, None
        if seed is not None:
            reseed(self._env, seed)
        self._env.reset()
        # robosuite's reset observation has its relative entries (e.g. gripper_to_cube_pos) zeroed:
        # recompute every observable from the reset state.
        return self._observation(self._env._get_observations(force_update=True)), {}

    def step(self, action: np.ndarray):
        raw, reward, done, _ = self._env.step(np.asarray(action, dtype=np.float64))
        success = bool(self._env._check_success())
        info = {"success": np.array([success])}
        return self._observation(raw), float(reward), success, bool(done) and not success, info

    def close_renderer(self) -> None:
        """Free the camera renderer's GL context (a new one is made at the next observation)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def close(self) -> None:
        self.close_renderer()
        self._env.close()
