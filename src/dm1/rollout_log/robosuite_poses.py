"""World-frame poses of robosuite end effectors and objects, in the form :class:`EpisodeLogger` takes.

robosuite's observation dict already holds world-frame poses as ``<name>_pos`` (3,) and ``<name>_quat``
(4,) in ``(x, y, z, w)`` order: ``robot0_eef_pos``/``robot0_eef_quat`` for the end effector (frame
``robot0_eef``) and e.g. ``cube_pos``/``cube_quat`` (Lift), ``SquareNut_pos``/``SquareNut_quat``
(Square) for objects. Relative poses (``<a>_to_<b>_pos``), joint positions and other keys without a
matching ``_quat`` are skipped. MuJoCo's own body quaternions are ``(w, x, y, z)``;
:func:`poses_from_mujoco_bodies` reorders them.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

__all__ = ["poses_from_mujoco_bodies", "poses_from_robosuite_obs"]

_POS, _QUAT = "_pos", "_quat"


def poses_from_robosuite_obs(obs: Mapping[str, Any]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``{frame: (position[3], quaternion_xyzw[4])}`` for every world pose in a robosuite observation.

    Args:
        obs: robosuite observation dict (``env.reset()`` / ``env.step()[0]``), arrays or lists.

    Returns:
        One entry per key pair ``<frame>_pos`` (3,) and ``<frame>_quat`` (4,) whose ``<frame>`` has no
        ``_to_`` in it, e.g. ``{"robot0_eef": ..., "cube": ...}`` for Lift, sorted by frame name.

    Raises:
        ValueError: the observation holds no end-effector pose (``robot<k>_eef_pos``/``_quat``), which
            means low-dim observations were not returned.
    """
    poses = {}
    for key in sorted(obs):
        if not key.endswith(_POS) or "_to_" in key:
            continue
        frame = key[: -len(_POS)]
        if frame + _QUAT not in obs:
            continue
        position = np.asarray(obs[key], dtype=np.float64)
        quaternion = np.asarray(obs[frame + _QUAT], dtype=np.float64)
        if position.shape == (3,) and quaternion.shape == (4,):
            poses[frame] = (position, quaternion)
    if not any(frame.startswith("robot") and frame.endswith("_eef") for frame in poses):
        raise ValueError(
            "observation has no end-effector pose (robot<k>_eef_pos / robot<k>_eef_quat); "
            f"keys are {sorted(obs)}"
        )
    return poses


def poses_from_mujoco_bodies(sim: Any, bodies: Iterable[str]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``{body: (position[3], quaternion_xyzw[4])}`` read from a MuJoCo sim (e.g. robosuite's ``env.sim``).

    Args:
        sim: object with ``model.body_name2id(name)``, ``data.body_xpos`` and ``data.body_xquat``
            (``(w, x, y, z)``), as robosuite's ``MjSim`` has.
        bodies: MuJoCo body names, e.g. ``env.cube.root_body`` (``"cube_main"``); each becomes a frame.

    Raises:
        ValueError: a body name the model does not have (the message names it).
    """
    poses = {}
    for body in bodies:
        try:
            body_id = sim.model.body_name2id(body)
        except ValueError as error:
            raise ValueError(f"MuJoCo model has no body named {body!r}") from error
        w, x, y, z = np.asarray(sim.data.body_xquat[body_id], dtype=np.float64)
        poses[body] = (np.array(sim.data.body_xpos[body_id], dtype=np.float64), np.array([x, y, z, w]))
    return poses
