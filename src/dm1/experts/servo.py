"""Proportional Cartesian servo that turns an :class:`ArmCommand` into one arm's OSC_POSE action.

robosuite's BASIC Panda controller takes, per arm, ``[dx, dy, dz, rx, ry, rz, grip]`` in ``[-1, 1]``:
a delta of the grip-site pose in the robot *base* frame (1.0 = 5 cm or 0.5 rad per control step, applied
to the achieved pose, rotation delta as axis-angle pre-multiplied), and ``grip`` (-1 opens, +1 closes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dm1.experts.geometry import quat_to_mat, rotvec_between
from dm1.utils.checks import check_range

__all__ = ["MAX_ROTATION", "MAX_TRANSLATION", "ArmCommand", "ArmServo", "ArmState"]

MAX_TRANSLATION = 0.05  # metres per control step at action 1.0
MAX_ROTATION = 0.5  # radians per control step at action 1.0


@dataclass(frozen=True)
class ArmState:
    """One arm as the observation shows it (world frame).

    Attributes:
        pos: grip-site position ``(3,)``, metres.
        rot: grip-site orientation ``(3, 3)``.
        width: finger opening in metres (sum of the two finger joints), ~0.08 open, ~0 closed.
    """

    pos: np.ndarray
    rot: np.ndarray
    width: float

    @classmethod
    def from_obs(cls, obs: dict[str, np.ndarray], arm: int) -> ArmState:
        """Read ``robot{arm}_eef_pos``, ``robot{arm}_eef_quat_site`` and ``robot{arm}_gripper_qpos``."""
        prefix = f"robot{arm}_"
        qpos = obs[prefix + "gripper_qpos"]
        return cls(
            pos=np.asarray(obs[prefix + "eef_pos"], dtype=float),
            rot=quat_to_mat(obs[prefix + "eef_quat_site"]),
            width=float(qpos[0] - qpos[1]),
        )


@dataclass(frozen=True)
class ArmCommand:
    """Where one arm should head next (world frame).

    Attributes:
        pos: target grip-site position ``(3,)``, metres.
        rot: target grip-site orientation ``(3, 3)``.
        grip: -1 opens, +1 closes.
        max_step: largest translation per control step in metres (before the speed gain).
    """

    pos: np.ndarray
    rot: np.ndarray
    grip: float
    max_step: float = MAX_TRANSLATION


class ArmServo:
    """Servo for one arm: ``action = clip(gain * error)`` in the arm's base frame.

    Args:
        base_rot: orientation ``(3, 3)`` of the robot base in the world (identity for single-arm tasks).
        gain: fraction of the error corrected per step, in ``(0, 1]``; it also scales the step limit,
            so it sets the demonstration's speed.
    """

    def __init__(self, base_rot: np.ndarray, gain: float) -> None:
        check_range("gain", gain, low=0.0, high=1.0, low_inclusive=False)
        self.base_rot = np.asarray(base_rot, dtype=float)
        self.gain = gain

    def action(self, state: ArmState, command: ArmCommand) -> np.ndarray:
        """The arm's action ``(7,)`` in ``[-1, 1]``: base-frame position delta, rotation delta, grip."""
        step = self.gain * (command.pos - state.pos)
        limit = min(self.gain * command.max_step, MAX_TRANSLATION)
        norm = np.linalg.norm(step)
        if norm > limit:
            step *= limit / norm
        turn = self.gain * rotvec_between(command.rot, state.rot)
        angle = np.linalg.norm(turn)
        if angle > MAX_ROTATION:
            turn *= MAX_ROTATION / angle
        to_base = self.base_rot.T
        return np.concatenate(
            [to_base @ step / MAX_TRANSLATION, to_base @ turn / MAX_ROTATION, [command.grip]]
        ).clip(-1.0, 1.0)
