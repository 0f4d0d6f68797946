"""Small synthetic robomimic HDF5 files for tests.

:func:`write_robomimic` writes robomimic's layout (``data/demo_i/{actions, rewards, dones, states, obs/*,
next_obs/*}``, ``num_samples``/``total``/``env_args`` attributes, optional ``mask/<split>``) with random
values from a seed, and returns the arrays written so tests can compare exact values.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import h5py
import numpy as np

__all__ = ["LIFT_OBS_DIMS", "write_robomimic"]

LIFT_OBS_DIMS = {
    "object": 10,
    "robot0_eef_pos": 3,
    "robot0_eef_quat": 4,
    "robot0_gripper_qpos": 2,
    "robot0_joint_pos": 7,
}
"""Low-dim keys and widths of a Lift file (``robot0_joint_pos`` is one the task does not use)."""


def write_robomimic(
    path: str | Path,
    lengths: Sequence[int] = (5, 3, 4),
    *,
    env_name: str = "Lift",
    obs_dims: Mapping[str, int] = LIFT_OBS_DIMS,
    action_dim: int = 7,
    image_keys: Sequence[str] = (),
    image_hw: tuple[int, int] = (8, 6),
    masks: Mapping[str, Sequence[str]] | None = None,
    seed: int = 0,
) -> dict[str, dict[str, np.ndarray]]:
    """Writes a file with one demo ``demo_i`` of ``lengths[i]`` steps each.

    Args:
        path: file to create.
        lengths: steps per demo.
        env_name: ``env_args["env_name"]``.
        obs_dims: ``{low-dim key: width}``; stored as float64 ``[N, width]`` like robomimic.
        action_dim: width of the float64 ``actions``.
        image_keys: image keys stored as uint8 ``[N, H, W, 3]``.
        image_hw: ``(H, W)`` of the images.
        masks: ``{split: demo names}`` written as bytes arrays under ``mask/``; ``None`` writes no mask group.
        seed: seed of the random values.

    Returns:
        ``{demo name: {"actions": [N, A], "<obs key>": [N, ...]}}``, the arrays as written.
    """
    rng = np.random.default_rng(seed)
    written = {}
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["total"] = int(sum(lengths))
        data.attrs["env_args"] = json.dumps({"env_name": env_name, "type": 1, "env_kwargs": {}})
        for i, n in enumerate(lengths):
            demo = data.create_group(f"demo_{i}")
            demo.attrs["num_samples"] = n
            arrays = {"actions": rng.uniform(-1.0, 1.0, (n, action_dim))}
            arrays.update({key: rng.normal(size=(n, width)) for key, width in obs_dims.items()})
            for key in obs_dims:
                if key.endswith("quat"):  # a quaternion is a unit vector, as in every robomimic file
                    arrays[key] /= np.linalg.norm(arrays[key], axis=-1, keepdims=True)
            arrays.update(
                {key: rng.integers(0, 256, (n, *image_hw, 3), dtype=np.uint8) for key in image_keys}
            )
            demo.create_dataset("actions", data=arrays["actions"])
            demo.create_dataset("rewards", data=np.eye(1, n, n - 1)[0])
            demo.create_dataset("dones", data=np.eye(1, n, n - 1, dtype=np.int64)[0])
            demo.create_dataset("states", data=rng.normal(size=(n, 4)))
            for group in ("obs", "next_obs"):
                obs = demo.create_group(group)
                for key in (*obs_dims, *image_keys):
                    obs.create_dataset(key, data=arrays[key])
            written[f"demo_{i}"] = arrays
        for split, names in (masks or {}).items():
            f.create_dataset(f"mask/{split}", data=np.array(names, dtype="S"))
    return written
