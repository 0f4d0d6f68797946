"""TwoArmTransport: robot0 uncovers the start bin and hands the hammer over; robot1 clears the trash
and puts the hammer into the target bin.

Success (robosuite): the hammer touches the target bin's floor and the trash cube the trash bin's floor.
Robot0 (base at y = -0.81, facing +y) works on the start bin, robot1 (y = +0.81, facing -y) on the
target and trash bins; the tables leave a gap at |y| < 0.3, so the hammer changes hands in the air at
``HANDOVER``. Phases, each a function of the observation:

robot0
    1. lid still over the hammer, or held: grasp the lid handle, lift it, carry it aside, drop it;
    2. hammer held by robot1: let go, rise straight up clear of the hammer, then park;
    3. hammer held by robot0: lift it out of the bin, turn its handle onto world y, bring its centre
       over ``HANDOVER`` and hold it there;
    4. otherwise grasp the hammer handle on its own half (any point of it: see below).
robot1
    1. trash not yet in the trash bin: pick the cube, carry it over the trash bin, drop it;
    2. hammer held by robot1: hold still until robot0's fingers are clear of the hammer, then carry it
       over the target bin, lower and release it;
    3. hammer held by robot0 over the handover point: grasp its handle on robot1's half;
    4. otherwise wait above the handover point.

"Held" means the fingers are closed to the object's width with the grip site on the object; for the
lifted hammer, up to the handle's diagonal (the box handle rolls in the grasp in the air).

What each rule fixes (``docs/experts.md`` has the measured effect):
- Objects in bins are approached from straight above (:func:`_grasp_from_above`): the gripper rises
  to ``_CLEAR_Z`` before travelling and goes lower only within ``_ABOVE_XY`` of the grasp point, so
  its fingers never cross a bin wall (0.95 m) on a diagonal descent.
- The hammer is grasped 1 cm above the handle's axis, and robot0 takes any point of its half of the
  handle: closing that low, robot0's gripper sags 1-3 cm towards its base along the handle, which a
  fixed grasp point counted as a miss (it rose and retried until the episode ended).
- In the bin, "held" needs the handle's width: the diagonal width is passed while the fingers are
  still closing, and lifting then knocked the hammer against the wall.
- Once the hammer is out of the bin, robot0 servos its centre onto ``HANDOVER`` directly: with the
  hammer's weight its gripper sags ~3 cm below a commanded height, and carry-then-rise rules
  alternated between rising and travelling without getting there at low servo gains.
- robot0 lets go and rises before it leaves, and robot1 waits for that: robot0's open fingers,
  retreating along the handle, caught the hammer's head and pulled it out of robot1's grasp.

Near its base (over the target and trash bins) robot1 cannot keep its gripper vertical and lands 1.5-2
cm off target: it tilts the gripper by ``_TILT1`` about world x and keeps finger angles within
``_WRIST_RANGE[1]`` of its base x axis (wider ones flip its wrist into joint limits). Knobs: the lid
drop point, wrist options, carry heights, speed, detours.
"""

from __future__ import annotations

import numpy as np

from dm1.experts.base import Expert, Knobs
from dm1.experts.geometry import quat_to_mat, rot_x, top_down_grasp, wrap_angle, yaw_of_quat
from dm1.experts.primitives import GraspPlan, carry_command, grasp_command, release_command
from dm1.experts.servo import ArmCommand, ArmState

__all__ = ["TransportExpert"]

HANDOVER = np.array([0.0, 0.0, 1.05])  # m: hammer centre during the handover
_CARRY_Z = 1.08  # m: travel height over bin walls (0.95)
_CLEAR_Z = 1.0  # m: lowest grip-site height at which the fingers pass over the bin walls
_ABOVE_XY = 0.03  # m: xy distance from a grasp point within which the gripper may go below _CLEAR_Z
_HANDLE_HALF = 0.1  # m: half length of the hammer handle (head beyond +0.1 along the hammer's z)
_GRIP_OFFSET = 0.045  # m: robot1's grasp point beyond the hammer centre, towards itself
_GRIP_SPAN0 = (-0.065, -0.025)  # m: where along the handle (towards robot1) robot0 may grasp
_HAMMER_WIDTH = 0.030  # m: finger width closed on the hammer handle (a 3 cm box)
_HAMMER_LIFT = 0.01  # m: grasp height above the handle's axis (lower, the fingertips drag on the bin floor)
_LID_WIDTH = 0.020  # m: finger width closed on the lid handle
_CUBE_WIDTH = 0.040  # m: finger width closed on the trash cube
_LID_DROP = np.array([-0.2, -0.45])  # m: free corner of robot0's table
_PARK0 = np.array([-0.1, -0.45, 1.1])
_CLEARANCE = 0.06  # m: height above the hammer centre at which robot0's open fingers clear its head
_WAIT1 = HANDOVER + np.array([0.0, 0.12, 0.1])
_BIN_HALF = 0.12  # m: inner half width of a bin, less a margin
_BIN_RELEASE_Z = 0.93  # m: object height at which it is dropped into a bin
# Finger-angle range (in each robot's base frame) the grasp may use, as for the single-arm experts.
_WRIST_RANGE = (np.deg2rad([0.0, 120.0]), np.deg2rad([0.0, 90.0]))  # robot0, robot1
_TILT1 = -0.2  # rad about world x, robot1 only


def _held(arm: ArmState, point: np.ndarray, width: float, tol: float = 0.03) -> bool:
    """Fingers closed to ``width`` (within -1 / +0.6 cm) with the grip site within ``tol`` of ``point``."""
    return np.linalg.norm(point - arm.pos) < tol and width - 0.01 < arm.width < width + 0.006


def _on_segment(arm: ArmState, centre: np.ndarray, axis: np.ndarray) -> bool:
    """Fingers closed on the hammer handle (segment ``centre +- _HANDLE_HALF * axis``): to its width in
    the bin, or up to its diagonal once lifted (the box handle can roll in the grasp in the air; in the
    bin that width means the fingers are still closing)."""
    s = np.clip(np.dot(arm.pos - centre, axis), -_HANDLE_HALF, _HANDLE_HALF)
    near = np.linalg.norm(centre + s * axis - arm.pos) < 0.025
    widest = np.sqrt(2) * _HAMMER_WIDTH + 0.004 if centre[2] > _CLEAR_Z - 0.05 else _HAMMER_WIDTH + 0.006
    return bool(near and _HAMMER_WIDTH - 0.01 < arm.width < widest)


def _grasp_from_above(
    arm: ArmState, grasp_pos: np.ndarray, grasp_rot: np.ndarray, object_width: float, plan: GraspPlan
) -> ArmCommand:
    """:func:`grasp_command` entered from straight above: farther than ``_ABOVE_XY`` from the grasp point
    in xy, a gripper below ``_CLEAR_Z`` first rises straight up, then travels at ``_CLEAR_Z`` (a diagonal
    descent to the hover point runs the fingers into a bin's wall)."""
    xy_err = float(np.linalg.norm(grasp_pos[:2] - arm.pos[:2]))
    if xy_err <= _ABOVE_XY:
        return grasp_command(arm, grasp_pos, grasp_rot, object_width, plan)
    if arm.pos[2] < _CLEAR_Z - 0.02:
        return ArmCommand(np.array([*arm.pos[:2], _CLEAR_Z]), arm.rot, -1.0)
    return ArmCommand(np.array([*plan.approach_xy(grasp_pos[:2], xy_err), _CLEAR_Z]), grasp_rot, -1.0)


def _clear_of(arm: ArmState, centre: np.ndarray) -> bool:
    """The gripper is above the hammer by ``_CLEARANCE`` or away from it (> 0.15 m in xy)."""
    return arm.pos[2] > centre[2] + _CLEARANCE or np.linalg.norm(arm.pos[:2] - centre[:2]) > 0.15


def _in_bin(pos: np.ndarray, bin_pos: np.ndarray) -> bool:
    return bool(np.all(np.abs(pos[:2] - bin_pos[:2]) < _BIN_HALF) and pos[2] < _BIN_RELEASE_Z + 0.01)


class TransportExpert(Expert):
    """Scripted TwoArmTransport expert (two Pandas, ``env_configuration="opposed"``)."""

    def draw(self, knobs: Knobs) -> None:
        self.base_yaw = [float(np.arctan2(r[1, 0], r[0, 0])) for r in self.base_rots]
        self.wrist_mode = knobs.mode(2)
        self.plans = [GraspPlan(hover=0.08 + knobs.height(), detour=knobs.detour()) for _ in range(2)]
        self.lid_drop = _LID_DROP + knobs.goal()
        self.carry_z = _CARRY_Z + 0.5 * knobs.height()

    def _finger_angle(self, robot: int, line: float) -> float:
        """World finger angle closing along world angle ``line`` (mod pi), inside the robot's range."""
        base = self.base_yaw[robot]
        options = [
            base + a
            for a in ((line - base) % np.pi, (line - base) % np.pi + np.pi)
            if _WRIST_RANGE[robot][0] <= a <= _WRIST_RANGE[robot][1]
        ] or [base + np.pi / 4]
        return options[min(self.wrist_mode, len(options) - 1)]

    def _rot(self, robot: int, phi: float) -> np.ndarray:
        """Gripper orientation with fingers along world angle ``phi`` (robot1 tilted by ``_TILT1``)."""
        rot = top_down_grasp(phi)
        return rot_x(_TILT1) @ rot if robot == 1 else rot

    def commands(self, obs: dict[str, np.ndarray]) -> list[ArmCommand]:
        arms = [ArmState.from_obs(obs, 0), ArmState.from_obs(obs, 1)]
        centre = obs["payload_pos"]
        axis = quat_to_mat(obs["payload_quat"])[:, 2]  # handle axis, towards the head
        held = [_on_segment(arm, centre, axis) for arm in arms]
        return [
            self._robot0(obs, arms[0], centre, axis, held),
            self._robot1(obs, arms, centre, axis, held),
        ]

    def _robot0(self, obs, arm: ArmState, centre, axis, held) -> ArmCommand:
        lid = obs["lid_handle_pos"]
        lid_line = yaw_of_quat(obs["lid_handle_quat"])  # the handle's thin side, across which to close
        lid_rot = self._rot(0, self._finger_angle(0, lid_line))
        lid_held = _held(arm, lid, _LID_WIDTH)
        if lid_held:
            if np.linalg.norm(lid[:2] - self.lid_drop) < 0.04:
                return ArmCommand(arm.pos, arm.rot, -1.0)
            return carry_command(
                arm, lid, self.lid_drop, self.carry_z + 0.05, arm.rot, lower_step=0.0, align_tol=0.0
            )
        if np.linalg.norm(lid[:2] - centre[:2]) < 0.12 and lid[2] > 0.9:
            return _grasp_from_above(arm, lid, lid_rot, _LID_WIDTH, self.plans[0])
        if held[1]:  # let go, rise clear of the hammer's head, then park
            if not _clear_of(arm, centre):
                return release_command(arm, centre[2] + _CLEARANCE + 0.02, np.sqrt(2) * _HAMMER_WIDTH)
            return ArmCommand(_PARK0, arm.rot, -1.0)
        # Robot0 holds the half of the handle nearer to itself and turns the handle onto world y.
        towards_robot1 = axis if axis[1] >= 0 else -axis
        line = float(np.arctan2(towards_robot1[1], towards_robot1[0]))
        if held[0]:
            phi = float(np.arctan2(arm.rot[1, 0], arm.rot[0, 0]))
            rot = self._rot(0, phi + wrap_angle(np.pi / 2 - line))
            if centre[2] > _CLEAR_Z:  # out of the bin: move the hammer's centre onto HANDOVER directly
                return ArmCommand(arm.pos + (HANDOVER - centre), rot, 1.0)
            return carry_command(arm, centre, HANDOVER[:2], HANDOVER[2], rot, lower_step=0.0, may_lower=False)
        # Any point of robot0's half of the handle will do: the gripper sags towards its base as it
        # closes this low, and a fixed point would call that a miss.
        along = np.clip(np.dot(arm.pos - centre, towards_robot1), *_GRIP_SPAN0)
        grasp = centre + along * towards_robot1 + np.array([0.0, 0.0, _HAMMER_LIFT])
        rot = self._rot(0, self._finger_angle(0, line + np.pi / 2))
        return _grasp_from_above(arm, grasp, rot, _HAMMER_WIDTH, self.plans[0])

    def _robot1(self, obs, arms: list[ArmState], centre, axis, held) -> ArmCommand:
        arm = arms[1]
        trash = obs["trash_pos"]
        trash_bin, target_bin = obs["trash_bin_pos"], obs["target_bin_pos"]
        cube_rot = self._rot(1, self._finger_angle(1, yaw_of_quat(obs["trash_quat"])))
        if not _in_bin(trash, trash_bin):
            if _held(arm, trash, _CUBE_WIDTH):
                if np.all(np.abs(trash[:2] - trash_bin[:2]) < 0.04) and trash[2] < _BIN_RELEASE_Z + 0.1:
                    return ArmCommand(arm.pos, arm.rot, -1.0)
                return carry_command(
                    arm, trash, trash_bin[:2], self.carry_z, cube_rot, lower_step=0.02, align_tol=0.035
                )
            return _grasp_from_above(
                arm, trash - np.array([0, 0, 0.005]), cube_rot, _CUBE_WIDTH, self.plans[1]
            )
        if held[1]:
            if not _clear_of(arms[0], centre):  # robot0's open fingers would drag the hammer back
                return ArmCommand(arm.pos, arm.rot, 1.0)
            if _in_bin(centre, target_bin):
                return release_command(arm, self.carry_z, _HAMMER_WIDTH)
            return carry_command(
                arm, centre, target_bin[:2], self.carry_z, arm.rot, lower_step=0.015, align_tol=0.03
            )
        at_handover = held[0] and np.linalg.norm(centre[:2] - HANDOVER[:2]) < 0.03 and abs(axis[0]) < 0.15
        if at_handover:
            towards_robot1 = axis if axis[1] >= 0 else -axis
            grasp = centre + _GRIP_OFFSET * towards_robot1
            rot = self._rot(1, self._finger_angle(1, 0.0))
            return grasp_command(arm, grasp, rot, _HAMMER_WIDTH, self.plans[1])
        if _in_bin(centre, target_bin):
            return release_command(arm, self.carry_z, _HAMMER_WIDTH)
        return ArmCommand(_WAIT1, self._rot(1, self._finger_angle(1, 0.0)), -1.0)
