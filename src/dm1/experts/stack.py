"""Stack: grasp the red cube from above, carry it over the green one, lower it on, let go.

Success (robosuite): the red cube more than 4 cm above the table, touching the green cube, not grasped.
Phases, chosen from the observation each step:

1. the red cube resting on the green one (centres within 1.5 cm in xy, its centre less than 1 cm above
   where it rests): open and retreat upward;
2. fingers closed on the red cube (width in its band, cube within 2 cm of the grip site): carry it at
   travel height, bring it over the green cube's centre (plus the episode's goal jitter), lower it;
3. otherwise grasp it (:func:`~dm1.experts.primitives.grasp_command`), as Lift does.

Knobs: grasp yaw among the cube's two distinct top-down grasps, hover and carry heights, speed, detour,
and a goal offset of up to 5 mm on the green cube's top.
"""

from __future__ import annotations

import numpy as np

from dm1.experts.base import Expert, Knobs
from dm1.experts.geometry import top_down_grasp, yaw_of_quat
from dm1.experts.primitives import GraspPlan, carry_command, grasp_command, release_command
from dm1.experts.servo import ArmCommand, ArmState

__all__ = ["StackExpert"]

_CUBE_A_WIDTH = 0.040  # m: the red cube's edge (robosuite: half-size 0.02)
_STACKED_HEIGHT = 0.045  # m: red centre above green centre when it rests on it (0.025 + 0.02)
_RELEASE_ABOVE = 0.01  # m: let go once the red cube is this close to resting
_STACKED_XY = 0.015  # m
_GOAL_JITTER_SCALE = 0.25  # of ExpertConfig.goal_jitter (0.02 m): up to 5 mm off the green cube's centre
_GRASP_DEPTH = 0.005  # m below the cube centre


class StackExpert(Expert):
    """Scripted Stack expert (one Panda)."""

    def draw(self, knobs: Knobs) -> None:
        self.yaw_mode = knobs.mode(2)
        self.plan = GraspPlan(hover=0.08 + knobs.height(), detour=knobs.detour())
        self.carry_z = self.env.table_offset[2] + 0.15 + knobs.height()
        self.retreat_z = self.env.table_offset[2] + 0.2
        self.goal_offset = knobs.goal(_GOAL_JITTER_SCALE)

    def commands(self, obs: dict[str, np.ndarray]) -> list[ArmCommand]:
        arm = ArmState.from_obs(obs, 0)
        red, green = obs["cubeA_pos"], obs["cubeB_pos"]
        on_green = (
            np.linalg.norm(red[:2] - green[:2]) < _STACKED_XY
            and red[2] < green[2] + _STACKED_HEIGHT + _RELEASE_ABOVE
        )
        if on_green:
            return [release_command(arm, self.retreat_z, _CUBE_A_WIDTH)]
        # Finger angle in [0, pi): the cube's faces repeat every 90 deg, the gripper every 180 deg.
        phi = yaw_of_quat(obs["cubeA_quat"]) % (np.pi / 2) + self.yaw_mode * np.pi / 2
        rot = top_down_grasp(phi)
        held = (
            np.linalg.norm(red - arm.pos) < 0.02 and _CUBE_A_WIDTH - 0.01 < arm.width < _CUBE_A_WIDTH + 0.002
        )
        if held:
            goal = green[:2] + self.goal_offset
            return [carry_command(arm, red, goal, self.carry_z, arm.rot, lower_step=0.01)]
        grasp = red - np.array([0.0, 0.0, _GRASP_DEPTH])
        return [grasp_command(arm, grasp, rot, _CUBE_A_WIDTH + 0.004, self.plan)]
