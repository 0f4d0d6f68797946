"""Rotation helpers for the experts (numpy, world frame, radians).

Conventions: quaternions are robosuite's ``(x, y, z, w)``; rotation matrices are ``(3, 3)`` and map
body-frame vectors to world-frame vectors; rotation vectors are axis * angle with angle in ``[0, pi]``.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "TOP_DOWN",
    "finger_angle",
    "quat_to_mat",
    "rot_x",
    "rot_z",
    "rotvec_between",
    "top_down_grasp",
    "wrap_angle",
    "yaw_of_quat",
]

#: Gripper pointing straight down with its fingers closing along world y (finger angle pi/2).
TOP_DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def wrap_angle(angle: float) -> float:
    """``angle`` wrapped into ``[-pi, pi)``."""
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


def quat_to_mat(quat: np.ndarray) -> np.ndarray:
    """Rotation matrix ``(3, 3)`` of a unit quaternion ``(x, y, z, w)``."""
    x, y, z, w = np.asarray(quat, dtype=float) / np.linalg.norm(quat)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def yaw_of_quat(quat: np.ndarray) -> float:
    """Heading (rotation about world z) of a quaternion ``(x, y, z, w)``, in ``[-pi, pi]``."""
    x, y, z, w = quat
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def rot_z(angle: float) -> np.ndarray:
    """Rotation matrix ``(3, 3)`` about world z by ``angle``."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_x(angle: float) -> np.ndarray:
    """Rotation matrix ``(3, 3)`` about world x by ``angle``."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def top_down_grasp(phi: float) -> np.ndarray:
    """Gripper orientation pointing down with the fingers closing along world angle ``phi``."""
    return rot_z(phi - np.pi / 2) @ TOP_DOWN


def finger_angle(rot: np.ndarray) -> float:
    """World angle of the finger-closing axis (the gripper's x axis) projected on the table plane."""
    return float(np.arctan2(rot[1, 0], rot[0, 0]))


def rotvec_between(target: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Rotation vector ``(3,)`` of ``target @ current.T``: the world-frame rotation taking ``current`` to ``target``."""
    rel = target @ current.T
    cos = np.clip((np.trace(rel) - 1) / 2, -1.0, 1.0)
    angle = np.arccos(cos)
    axis = np.array([rel[2, 1] - rel[1, 2], rel[0, 2] - rel[2, 0], rel[1, 0] - rel[0, 1]])
    if angle < 1e-6:
        return 0.5 * axis
    if np.pi - angle < 1e-3:
        # Near a half turn the antisymmetric part vanishes: take the axis from the symmetric part.
        sym = (rel + np.eye(3)) / 2
        axis = sym[:, int(np.argmax(np.diag(sym)))]
        return angle * axis / np.linalg.norm(axis)
    return angle * axis / (2 * np.sin(angle))
