"""One PPO decision is one action chunk: a dm1 env whose step executes a chunk's executed actions.

:func:`decision_env` puts torchrl's :class:`~torchrl.envs.transforms.MultiAction` on top of
:func:`dm1.envs.make_env`: an ``"action"`` ``[*B, act_steps, A]`` (normalised, as the policy writes it)
is executed one control step at a time below it, the normaliser, the observation history and the
success flag running at the control frequency as in the demonstrations; the decision's reward is the
sum of the executed steps' (robosuite's sparse reward: 1 at success, where the episode ends), and an
episode that ends inside a chunk skips the chunk's remaining actions. Discounting is per decision.
"""

from __future__ import annotations

from torchrl.envs import TransformedEnv
from torchrl.envs.transforms import MultiAction

from dm1.envs import make_env
from dm1.train.inference_checkpoint import LoadedPolicy

__all__ = ["decision_env"]


def decision_env(
    loaded: LoadedPolicy, num_envs: int = 1, seed: int = 0, max_episode_steps: int | None = None
) -> TransformedEnv:
    """The env ``loaded``'s contract asks for (task, observations, history, normaliser), stepping one
    chunk per step. ``num_envs > 1``: a ``ParallelEnv`` of worker processes (batch ``[num_envs]``);
    ``max_episode_steps`` is in control steps (default: the task's robomimic horizon)."""
    spec = loaded.spec
    env = make_env(
        spec.task,
        obs=spec.obs,
        cameras=spec.cameras or None,
        image_size=spec.image_size,
        num_envs=num_envs,
        seed=seed,
        normalizer=loaded.normalizer,
        obs_horizon=spec.obs_horizon,
        max_episode_steps=max_episode_steps,
    )
    return TransformedEnv(env, MultiAction(reward_aggregation="sum"))
