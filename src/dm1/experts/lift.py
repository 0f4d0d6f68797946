"""Lift: grasp the cube from above and raise it (success: cube more than 4 cm above the table).

Phases, chosen from the observation each step:

1. fingers closed on the cube (width in the cube's band, cube within 2 cm of the grip site): lift;
2. otherwise :func:`~dm1.experts.primitives.grasp_command` (hover, align, descend, close).

Knobs: grasp yaw among the cube's two distinct top-down grasps (90 deg apart), hover and lift heights,
speed, and a detour on the way to the hover point.
"""

from __future__ import annotations

import numpy as np

from dm1.experts.base import Expert, Knobs
from dm1.experts.geometry import top_down_grasp, yaw_of_quat
from dm1.experts.primitives import GraspPlan, grasp_command
from dm1.experts.servo import ArmCommand, ArmState

__all__ = ["LiftExpert"]

_CUBE_WIDTH = (0.040, 0.044)  # m: robosuite draws the cube edge in this range
_GRASP_DEPTH = 0.005  # m below the cube centre


class LiftExpert(Expert):
    """Scripted Lift expert (one Panda)."""

    def draw(self, knobs: Knobs) -> None:
        self.yaw_mode = knobs.mode(2)
        self.plan = GraspPlan(hover=0.08 + knobs.height(), detour=knobs.detour())
        self.lift_z = self.env.table_offset[2] + 0.15 + knobs.height()

    def commands(self, obs: dict[str, np.ndarray]) -> list[ArmCommand]:
        arm = ArmState.from_obs(obs, 0)
        cube = obs["cube_pos"]
        # Finger angle in [0, pi): the cube's faces repeat every 90 deg, the gripper every 180 deg.
        phi = yaw_of_quat(obs["cube_quat"]) % (np.pi / 2) + self.yaw_mode * np.pi / 2
        rot = top_down_grasp(phi)
        near = np.linalg.norm(cube - arm.pos) < 0.02
        if near and _CUBE_WIDTH[0] - 0.01 < arm.width < _CUBE_WIDTH[1] + 0.002:
            return [ArmCommand(np.array([*cube[:2], self.lift_z]), rot, 1.0)]
        grasp = cube - np.array([0.0, 0.0, _GRASP_DEPTH])
        return [grasp_command(arm, grasp, rot, _CUBE_WIDTH[1], self.plan)]
