"""The :class:`Expert` interface and the per-episode knob draws shared by every task's expert.

An expert is reset once per episode with a generator (it draws that episode's knobs: grasp mode,
heights, speed, detour, goal jitter) and then maps each robosuite observation dict to an action. The
only hidden state is those episode-fixed knobs; every phase decision is a function of the observation.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from dm1.experts.config import ExpertConfig
from dm1.experts.servo import ArmCommand, ArmServo, ArmState

__all__ = ["Expert", "Knobs"]


class Knobs:
    """Per-episode draws from ``rng`` that fall back to fixed values when a knob is off.

    Args:
        rng: the episode's generator.
        config: which knobs are on and their ranges.
    """

    def __init__(self, rng: np.random.Generator, config: ExpertConfig) -> None:
        self.rng = rng
        self.config = config

    def _on(self, flag: bool = True) -> bool:
        return self.config.multimodal and flag

    def mode(self, count: int) -> int:
        """A grasp mode index in ``[0, count)``; 0 when grasp modes are off."""
        return int(self.rng.integers(count)) if self._on(self.config.grasp_modes) else 0

    def mode_fraction(self) -> float:
        """A continuous grasp mode in ``[0, 1)``; 0.5 when grasp modes are off."""
        return float(self.rng.random()) if self._on(self.config.grasp_modes) else 0.5

    def height(self) -> float:
        """A height offset in metres in ``[-height_jitter, height_jitter]``; 0 when off."""
        jitter = self.config.height_jitter
        return float(self.rng.uniform(-jitter, jitter)) if self._on() else 0.0

    def speed(self) -> float:
        """A servo gain in ``speed_range``; its upper end when off."""
        low, high = self.config.speed_range
        return float(self.rng.uniform(low, high)) if self._on() else high

    def detour(self) -> np.ndarray:
        """An xy offset ``(2,)`` in metres with norm up to ``detour``; zeros when off."""
        if not self._on():
            return np.zeros(2)
        angle = self.rng.uniform(0, 2 * np.pi)
        return self.rng.uniform(0, self.config.detour) * np.array([np.cos(angle), np.sin(angle)])

    def goal(self, scale: np.ndarray | float = 1.0) -> np.ndarray:
        """An xy offset ``(2,)`` in ``[-goal_jitter, goal_jitter] * scale``; zeros when off."""
        jitter = self.config.goal_jitter * np.broadcast_to(scale, (2,))
        return self.rng.uniform(-jitter, jitter) if self._on() else np.zeros(2)


class Expert(ABC):
    """A scripted expert for one robosuite task.

    Args:
        env: the robosuite environment it acts in (read for scene constants such as the table height,
            goal positions and robot base frames; the moving state comes from the observation).
        config: knob settings.

    Subclasses implement :meth:`draw` (the episode's knobs) and :meth:`commands` (one
    :class:`ArmCommand` per arm from the observation).
    """

    def __init__(self, env, config: ExpertConfig | None = None) -> None:
        self.env = env
        self.config = config or ExpertConfig()
        self.base_rots = [
            np.asarray(robot.part_controllers["right"].origin_ori, dtype=float) for robot in env.robots
        ]
        self.servos: list[ArmServo] = []

    def reset(self, rng: np.random.Generator) -> None:
        """Draw this episode's knobs from ``rng`` (call after ``env.reset()``)."""
        knobs = Knobs(rng, self.config)
        self.servos = [ArmServo(base_rot, knobs.speed()) for base_rot in self.base_rots]
        self.draw(knobs)

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """The action ``(7 * arms,)`` in ``[-1, 1]`` for robosuite observation dict ``obs``."""
        if not self.servos:
            raise RuntimeError("call reset(rng) before act(obs)")
        commands = self.commands(obs)
        return np.concatenate(
            [
                servo.action(ArmState.from_obs(obs, i), cmd)
                for i, (servo, cmd) in enumerate(zip(self.servos, commands, strict=True))
            ]
        )

    @abstractmethod
    def draw(self, knobs: Knobs) -> None:
        """Draw and store the episode's knobs."""

    @abstractmethod
    def commands(self, obs: dict[str, np.ndarray]) -> list[ArmCommand]:
        """One :class:`ArmCommand` per arm for observation ``obs``."""
