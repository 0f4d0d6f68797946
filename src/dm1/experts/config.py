"""Knobs of the scripted experts, as one validated dataclass.

Each knob is drawn once per episode from the expert's generator (:func:`dm1.experts.seeds.expert_rng`),
so one seed gives one deterministic demonstration and different seeds give different *modes*. With
``multimodal=False`` every knob takes its fixed default (first grasp option, mid heights, full speed, no
detour, no goal jitter): a unimodal expert for debugging and comparison.
"""

from __future__ import annotations

from dataclasses import dataclass

from dm1.utils.checks import check_range

__all__ = ["ExpertConfig"]


@dataclass(frozen=True)
class ExpertConfig:
    """What makes demonstrations diverse, and when an episode ends.

    Attributes:
        multimodal: master switch; ``False`` fixes every knob below to its deterministic value.
            Defaults to ``True``.
        grasp_modes: pick among symmetric grasps (cube: 2 yaws 90 deg apart; can: any yaw in +-90 deg;
            nut/hammer: the two 180-deg wrist options) and, for square, among the 3 reachable final nut
            yaws. Defaults to ``True``.
        height_jitter: half-width in metres of the uniform jitter on hover, carry and lift heights.
            Defaults to ``0.03``.
        speed_range: ``(low, high)`` range of the servo gain, a fraction of the largest step; lower is
            slower and gives longer demonstrations. Within ``(0, 1]``. Defaults to ``(0.6, 1.0)``.
        detour: largest lateral offset in metres of the curved approach to the first hover point; the
            offset shrinks to zero as the gripper gets there. Defaults to ``0.03``.
        goal_jitter: half-width in metres of the uniform jitter on placement goals (always inside the
            task's success region). Defaults to ``0.02``.
        steps_after_success: control steps recorded after ``env._check_success()`` first holds; the
            episode ends after them (robomimic demonstrations end at success). Defaults to ``2``.
        action_noise: standard deviation of Gaussian noise added to the arm part of every action the
            env *executes* (each arm's 6 pose dims in ``[-1, 1]`` units; grippers untouched), while the
            demonstration records the expert's own action for the state it saw: DART-style noise
            injection (Laskey et al. 2017), so the demonstrations show the corrections back to the
            expert's path, and re-grasps after a slip, that a learned policy's own errors call for.
            Kept by :attr:`~dm1.experts.rollout.ExpertEpisode.executed_actions`. Not a diversity knob: it
            applies with ``multimodal=False`` too. Defaults to ``0.0`` (none).
    """

    multimodal: bool = True
    grasp_modes: bool = True
    height_jitter: float = 0.03
    speed_range: tuple[float, float] = (0.6, 1.0)
    detour: float = 0.03
    goal_jitter: float = 0.02
    steps_after_success: int = 2
    action_noise: float = 0.0

    def __post_init__(self) -> None:
        check_range("action_noise", self.action_noise, low=0, high=0.5)
        check_range("height_jitter", self.height_jitter, low=0, high=0.05, suffix="m")
        low, high = self.speed_range
        if not 0.0 < low <= high <= 1.0:
            raise ValueError(f"speed_range must satisfy 0 < low <= high <= 1, got {self.speed_range}")
        check_range("detour", self.detour, low=0, high=0.1, suffix="m")
        check_range("goal_jitter", self.goal_jitter, low=0, high=0.03, suffix="m")
        check_range("steps_after_success", self.steps_after_success, low=0)
