"""PickPlaceCan: grasp the can from above and drop it into its bin quadrant.

Success (robosuite): can centre inside x in (0.1, 0.295), y in (0.28, 0.525), z in (0.8, 0.9) and the
gripper more than ~4 cm from the can. Phases, chosen from the observation each step:

1. can inside its quadrant below the bin walls: open and retreat upward;
2. fingers closed on the can (width in the can's band, grasp point within 3 cm of the grip site): carry it at
   travel height, bring the *can* over the goal, lower it; open once its centre is low enough;
3. otherwise grasp it (:func:`~dm1.experts.primitives.grasp_command`).

Knobs: grasp yaw (any finger angle within +-60 deg of the home one: the can is round, and wider
wrist turns hit joint limits near the goal), hover and
carry heights, speed, detour, and the goal inside the quadrant (jitter of up to 2 cm in x, 1.5 cm in y
around (0.16, 0.33), which stays within reach; the quadrant centre (0.2, 0.4) is at the arm's joint limit).
"""

from __future__ import annotations

import numpy as np

from dm1.experts.base import Expert, Knobs
from dm1.experts.geometry import top_down_grasp
from dm1.experts.primitives import GraspPlan, carry_command, grasp_command, release_command
from dm1.experts.servo import ArmCommand, ArmState

__all__ = ["CanExpert"]

_CAN_WIDTH = 0.050  # m: finger width when closed on the can
_GRASP_ABOVE_CENTRE = 0.02  # m
_GOAL = np.array([0.16, 0.33])
_GOAL_JITTER_SCALE = np.array([1.0, 0.75])  # less jitter along y, towards the edge of reach
_QUADRANT = (np.array([0.1, 0.28]), np.array([0.295, 0.525]))
_RELEASE_Z = 0.895  # m: can-centre height at which it is let go (success needs < 0.9; rests at 0.86)
_RETREAT_Z = 1.05
_YAW_SPREAD = np.deg2rad(120)  # grasp finger angles span +-60 deg around the home one
_ALIGN = 0.015  # m: can-over-goal xy error at which lowering starts (the quadrant is 19.5 x 24.5 cm)


class CanExpert(Expert):
    """Scripted PickPlaceCan expert (one Panda)."""

    def draw(self, knobs: Knobs) -> None:
        self.phi = np.pi / 2 + _YAW_SPREAD * (knobs.mode_fraction() - 0.5)
        self.plan = GraspPlan(hover=0.08 + knobs.height(), detour=knobs.detour())
        self.carry_z = 1.05 + 0.5 * knobs.height()
        self.goal = _GOAL + knobs.goal(_GOAL_JITTER_SCALE)

    def commands(self, obs: dict[str, np.ndarray]) -> list[ArmCommand]:
        arm = ArmState.from_obs(obs, 0)
        can = obs["Can_pos"]
        rot = top_down_grasp(self.phi)
        in_quadrant = bool(np.all(_QUADRANT[0] < can[:2]) and np.all(can[:2] < _QUADRANT[1]))
        if in_quadrant and can[2] < _RELEASE_Z:
            return [release_command(arm, _RETREAT_Z, _CAN_WIDTH)]
        grasp = can + np.array([0.0, 0.0, _GRASP_ABOVE_CENTRE])
        held = np.linalg.norm(grasp - arm.pos) < 0.03 and _CAN_WIDTH - 0.01 < arm.width < _CAN_WIDTH + 0.003
        if held:
            return [carry_command(arm, can, self.goal, self.carry_z, rot, lower_step=0.015, align_tol=_ALIGN)]
        return [grasp_command(arm, grasp, rot, _CAN_WIDTH, self.plan)]
