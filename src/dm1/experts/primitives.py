"""Phase machinery shared by all experts: grasp, carry-and-lower, release.

Each primitive maps the *current* observation (arm pose, finger width, object poses) plus the episode's
fixed knobs to an :class:`ArmCommand`; none keeps state between steps. Which primitive runs is also
decided from the observation by each task's expert (e.g. "the fingers are closed on the object" selects
carrying), so a policy that sees the same observation can reproduce the decision.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dm1.experts.geometry import rotvec_between
from dm1.experts.servo import ArmCommand, ArmState

__all__ = ["GraspPlan", "carry_command", "grasp_command", "release_command"]

_ALIGN_XY = 0.01  # m: xy error below which the gripper descends onto the grasp point
_ALIGN_ROT = 0.15  # rad: orientation error below which it descends
_AT_GRASP = 0.012  # m: height above the grasp point at which the fingers close
_CLOSE_XY = 0.02  # m: xy error tolerated at that height (looser than _ALIGN_XY: closing may shift the object)
_CLEAR_XY = 0.02  # m: xy error above which a low gripper first rises to hover height


@dataclass(frozen=True)
class GraspPlan:
    """Episode-fixed shape of a grasp approach.

    Attributes:
        hover: height in metres above the grasp point at which the gripper aligns before descending.
        detour: xy offset ``(2,)`` in metres added to the hover point when far from it; it shrinks
            linearly to zero within ``detour_radius`` of the hover point, giving a curved approach.
        descend_step: largest descent per control step, metres.
        detour_radius: distance in metres over which the detour fades out.
    """

    hover: float
    detour: np.ndarray
    descend_step: float = 0.03
    detour_radius: float = 0.15

    def approach_xy(self, grasp_xy: np.ndarray, xy_err: float) -> np.ndarray:
        """Where to head in xy ``(2,)`` while ``xy_err`` metres from the grasp point: the detour added,
        fading linearly to zero within ``detour_radius``."""
        return grasp_xy + min(1.0, xy_err / self.detour_radius) * self.detour


def grasp_command(
    arm: ArmState, grasp_pos: np.ndarray, grasp_rot: np.ndarray, object_width: float, plan: GraspPlan
) -> ArmCommand:
    """Approach, align over, descend onto and close on a grasp pose.

    Args:
        arm: the arm's current state.
        grasp_pos: world position ``(3,)`` the grip site should reach before closing.
        grasp_rot: gripper orientation ``(3, 3)`` at the grasp.
        object_width: width in metres the fingers close on; descent waits until they are open wider.
        plan: the episode's approach knobs.

    Returns:
        close at the grasp pose; else descend if aligned and open; else rise if low and off to the side;
        else go to the (detoured) hover point, fingers opening.
    """
    xy_err = float(np.linalg.norm(grasp_pos[:2] - arm.pos[:2]))
    height = arm.pos[2] - grasp_pos[2]
    aligned = xy_err < _ALIGN_XY and np.linalg.norm(rotvec_between(grasp_rot, arm.rot)) < _ALIGN_ROT
    if height < _AT_GRASP and xy_err < _CLOSE_XY:
        return ArmCommand(grasp_pos, grasp_rot, 1.0)
    hover_z = grasp_pos[2] + plan.hover
    if aligned and arm.width > object_width + 0.01:
        return ArmCommand(grasp_pos, grasp_rot, -1.0, plan.descend_step)
    if xy_err > _CLEAR_XY and arm.pos[2] < hover_z - 0.03:
        return ArmCommand(np.array([*arm.pos[:2], hover_z]), arm.rot, -1.0)
    target = np.array([*plan.approach_xy(grasp_pos[:2], xy_err), hover_z])
    return ArmCommand(target, grasp_rot, -1.0)


def carry_command(
    arm: ArmState,
    held_point: np.ndarray,
    goal_xy: np.ndarray,
    carry_z: float,
    rot: np.ndarray,
    lower_step: float,
    align_tol: float = 0.006,
    far_tol: float = 0.03,
    may_lower: bool = True,
) -> ArmCommand:
    """Carry a held object at ``carry_z``, bring ``held_point`` over ``goal_xy``, then lower it.

    Args:
        arm: the arm's current state (fingers closed on the object).
        held_point: world position ``(3,)`` of the object point that must end over the goal.
        goal_xy: goal ``(2,)`` in world metres.
        carry_z: grip-site travel height, metres.
        rot: gripper orientation ``(3, 3)`` to hold while travelling; applied only once the gripper is
            within 3 cm of ``carry_z`` (lift straight up first, turn after).
        lower_step: descent per control step once aligned, metres.
        align_tol: xy error in metres below which the object is lowered.
        far_tol: xy error in metres above which a low gripper first rises to ``carry_z``.
        may_lower: ``False`` holds the height even when aligned (e.g. until the object has turned).

    Returns:
        rise straight up if low and far (or not allowed to lower); else move at carry height (or re-centre at the current height
        when within ``far_tol``); else lower by ``lower_step`` while re-centring. Fingers stay closed.
    """
    err = goal_xy - held_point[:2]
    dist = float(np.linalg.norm(err))
    high = arm.pos[2] > carry_z - 0.03
    target_rot = rot if high else arm.rot
    if (dist > far_tol or not may_lower) and not high:
        return ArmCommand(np.array([*arm.pos[:2], carry_z]), target_rot, 1.0)
    if dist > align_tol or not may_lower:
        z = carry_z if dist > far_tol else arm.pos[2]
        return ArmCommand(np.array([*(arm.pos[:2] + err), z]), target_rot, 1.0)
    return ArmCommand(np.array([*(arm.pos[:2] + err), arm.pos[2] - lower_step]), target_rot, 1.0, lower_step)


def release_command(arm: ArmState, retreat_z: float, object_width: float) -> ArmCommand:
    """Open the fingers, then (once wider than the object) rise straight up to ``retreat_z``."""
    if arm.width < object_width + 0.01:
        return ArmCommand(arm.pos, arm.rot, -1.0)
    return ArmCommand(np.array([*arm.pos[:2], retreat_z]), arm.rot, -1.0)
