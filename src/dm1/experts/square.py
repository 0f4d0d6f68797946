"""NutAssemblySquare: grasp the square nut by its handle and drop it over the square peg.

Success (robosuite): nut centre within 3 cm (x and y) of peg 1 at about (0.23, 0.10), nut z < 0.85, and
the gripper away from the nut. The handle is at ``nut + Rz(yaw) (0.054, 0, 0)``. Phases, chosen from the
observation each step:

1. nut centred on the peg and low (within 1.5 cm in xy, z < 0.855): open and retreat upward;
2. fingers closed on the handle (width in the handle's band, handle within 3.5 cm of the grip site):
   lift straight up, turn the nut to its final yaw (only once up), bring the nut centre over the peg,
   hold height until within 6 mm, then lower 1.2 cm per step while re-centring;
3. otherwise (not yet grasped, or the handle slipped away) grasp the handle.

Knobs: the wrist's two 180-degree grasp options (where both are within the wrist's range), the final
nut yaw among the reachable {90, 180, -90} deg (0 points the handle out of reach), hover and carry
heights, speed, and the approach detour.
"""

from __future__ import annotations

import numpy as np

from dm1.experts.base import Expert, Knobs
from dm1.experts.geometry import finger_angle, rot_z, top_down_grasp, wrap_angle, yaw_of_quat
from dm1.experts.primitives import GraspPlan, carry_command, grasp_command, release_command
from dm1.experts.servo import ArmCommand, ArmState

__all__ = ["SquareExpert"]

_HANDLE = np.array([0.054, 0.0, 0.0])  # m, in the nut frame
_HANDLE_WIDTH = 0.030  # m: finger width when closed on the handle
# Finger angles (see geometry.finger_angle) the Panda wrist reaches: about [-25, 310] deg in free space
# (joint 7 at +-2.9 rad), less with the arm stretched over the peg: grasps above 225 deg and final angles past 160 deg stall.
_GRASP_RANGE = np.deg2rad([0.0, 225.0])
_FINAL_RANGE = np.deg2rad([-10.0, 160.0])
_FINAL_YAWS = (np.pi / 2, np.pi, -np.pi / 2)
_RELEASE_Z = 0.855
_RETREAT_Z = 1.0


class SquareExpert(Expert):
    """Scripted NutAssemblySquare expert (one Panda)."""

    def draw(self, knobs: Knobs) -> None:
        self.wrist_mode = knobs.mode(2)
        self.yaw_choice = knobs.mode_fraction()
        self.plan = GraspPlan(hover=0.07 + knobs.height(), detour=knobs.detour())
        self.carry_z = 1.0 + 0.5 * knobs.height()
        self.peg = np.array(self.env.sim.data.body_xpos[self.env.peg1_body_id][:2])

    def grasp_angle(self, nut_yaw: float) -> float:
        """Finger angle for grasping the handle: across it, one of the two wrist options where both reach."""
        across = (nut_yaw + np.pi / 2) % np.pi  # in [0, pi): within 90 deg of neutral
        options = [a for a in (across, across + np.pi) if _GRASP_RANGE[0] <= a <= _GRASP_RANGE[1]]
        return options[min(self.wrist_mode, len(options) - 1)]

    def final_yaw(self, nut_yaw: float, phi: float) -> float:
        """Target nut yaw: one of the reachable ``_FINAL_YAWS`` (same choice while the nut turns)."""
        feasible = [
            yaw
            for yaw in _FINAL_YAWS
            if abs(wrap_angle(yaw - nut_yaw)) < np.deg2rad(150)
            and _FINAL_RANGE[0] <= phi + wrap_angle(yaw - nut_yaw) <= _FINAL_RANGE[1]
        ] or [min(_FINAL_YAWS, key=lambda yaw: abs(wrap_angle(yaw - nut_yaw)))]
        return feasible[int(self.yaw_choice * len(feasible))]

    def commands(self, obs: dict[str, np.ndarray]) -> list[ArmCommand]:
        arm = ArmState.from_obs(obs, 0)
        nut = obs["SquareNut_pos"]
        nut_yaw = yaw_of_quat(obs["SquareNut_quat"])
        handle = nut + rot_z(nut_yaw) @ _HANDLE
        if np.linalg.norm(nut[:2] - self.peg) < 0.015 and nut[2] < _RELEASE_Z:
            return [release_command(arm, _RETREAT_Z, _HANDLE_WIDTH)]
        held = (
            np.linalg.norm(handle - arm.pos) < 0.035
            and _HANDLE_WIDTH - 0.01 < arm.width < _HANDLE_WIDTH + 0.006
        )
        if held:
            # Finger angle unwrapped into the wrist's range, [-30, 330) deg.
            phi = (finger_angle(arm.rot) + np.pi / 6) % (2 * np.pi) - np.pi / 6
            turn = wrap_angle(self.final_yaw(nut_yaw, phi) - nut_yaw)
            rot = top_down_grasp(phi + turn)
            return [
                carry_command(
                    arm, nut, self.peg, self.carry_z, rot, lower_step=0.012, may_lower=abs(turn) < 0.05
                )
            ]
        return [
            grasp_command(arm, handle, top_down_grasp(self.grasp_angle(nut_yaw)), _HANDLE_WIDTH, self.plan)
        ]
