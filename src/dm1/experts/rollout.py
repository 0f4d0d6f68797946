"""Run one expert episode and keep what a robomimic demonstration needs."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dm1.data.robomimic_file import file_obs_key
from dm1.experts.base import Expert
from dm1.experts.envs import reset_with_seed
from dm1.experts.seeds import expert_rng

__all__ = ["ExpertEpisode", "run_episode"]


@dataclass
class ExpertEpisode:
    """One rollout of ``N`` control steps.

    Attributes:
        seed: scene seed it was reset with.
        success: whether ``env._check_success()`` held at the end (and at some earlier step ``steps_after_success``
            steps before it).
        obs: dataset key -> array ``(N + 1, ...)``: the observation before each step plus the last one
            (``obs[:-1]`` are robomimic's ``obs``, ``obs[1:]`` its ``next_obs``).
        actions: ``(N, A)`` float64 in ``[-1, 1]``: the expert's action for the state before each step
            (the label a policy learns).
        executed_actions: ``(N, A)``: what the env executed (``actions`` plus the
            :attr:`~dm1.experts.ExpertConfig.action_noise`, clipped to ``[-1, 1]``; ``actions`` without it).
        rewards: ``(N,)`` robosuite's sparse reward (1.0 at success).
        dones: ``(N,)`` int64, 1 at the last step of a successful episode.
        states: ``(N, D)`` MuJoCo states (``env.sim.get_state().flatten()``) before each step.
        model_file: the episode's MJCF (``env.sim.model.get_xml()``).
    """

    seed: int
    success: bool
    obs: dict[str, np.ndarray]
    actions: np.ndarray
    executed_actions: np.ndarray
    rewards: np.ndarray
    dones: np.ndarray
    states: np.ndarray
    model_file: str

    @property
    def num_samples(self) -> int:
        """Number of control steps ``N``."""
        return len(self.actions)


def _select(raw: dict[str, np.ndarray], keys: tuple[str, ...]) -> dict[str, np.ndarray]:
    return {file_obs_key(key): np.asarray(raw[key]) for key in keys}


def run_episode(
    env,
    expert: Expert,
    seed: int,
    obs_keys: tuple[str, ...],
    steps_after_success: int,
    action_noise: float = 0.0,
) -> ExpertEpisode:
    """Roll ``expert`` out in ``env`` from the scene of ``seed``.

    The episode ends ``steps_after_success`` steps after success first holds, or at the env's horizon.

    Args:
        env: robosuite environment.
        expert: the task's expert (reset here with :func:`~dm1.experts.seeds.expert_rng` of ``seed``).
        seed: scene seed.
        obs_keys: robosuite observation keys to keep (low-dim; images are rendered afterwards from
            ``states``, :mod:`dm1.data.render_demos`).
        steps_after_success: extra steps recorded once successful.
        action_noise: std of the noise on the executed arm actions (:class:`~dm1.experts.ExpertConfig`),
            drawn from a generator of its own for ``seed`` (the scene and the expert's knobs are those of
            the noise-free episode).
    """
    raw = reset_with_seed(env, seed)
    expert.reset(expert_rng(seed))
    model_file = env.sim.model.get_xml()
    noise_rng = np.random.default_rng(np.random.SeedSequence([seed, 0xDA27]))
    frames, actions, executed, rewards, states = [_select(raw, obs_keys)], [], [], [], []
    first_success = None
    done = False
    while not done:
        states.append(env.sim.get_state().flatten())
        action = expert.act(raw)
        run = action
        if action_noise:
            arm = (np.arange(len(action)) % 7) < 6  # each arm: 6 pose dims, then its gripper
            run = np.clip(action + action_noise * noise_rng.standard_normal(len(action)) * arm, -1.0, 1.0)
        raw, reward, done, _ = env.step(run)
        frames.append(_select(raw, obs_keys))
        actions.append(action)
        executed.append(run)
        rewards.append(reward)
        if first_success is None and env._check_success():
            first_success = len(actions)
        if first_success is not None and len(actions) - first_success >= steps_after_success:
            done = True
    success = first_success is not None and bool(env._check_success())
    dones = np.zeros(len(actions), dtype=np.int64)
    dones[-1] = int(success)
    return ExpertEpisode(
        seed=seed,
        success=success,
        obs={key: np.stack([f[key] for f in frames]) for key in frames[0]},
        actions=np.asarray(actions, dtype=np.float64),
        executed_actions=np.asarray(executed, dtype=np.float64),
        rewards=np.asarray(rewards, dtype=np.float64),
        dones=dones,
        states=np.asarray(states),
        model_file=model_file,
    )
