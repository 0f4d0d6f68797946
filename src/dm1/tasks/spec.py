"""What a task is: :class:`TaskSpec`, the one place that knows a robosuite task's settings, observation
layout, scripted expert and recipe defaults (each task's module in :mod:`dm1.tasks` holds one).

Observation modes (:meth:`TaskSpec.observation_keys`): ``"low_dim"`` observes ``low_dim_keys`` (the arms'
proprioception and ``object-state``); ``"image"`` observes the cameras and the proprioception only, as
robomimic's image datasets do: where the objects are must come from the pixels.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import import_module
from typing import NamedTuple

__all__ = [
    "ACTION_DIM_PER_ARM",
    "OBJECT_STATE_KEY",
    "PROPRIO_DIM_PER_ARM",
    "ObjectStateLayout",
    "TaskRecipes",
    "TaskSpec",
    "arm_keys",
]

#: ``robot<k>_eef_pos`` (3) + ``robot<k>_eef_quat`` (4) + ``robot<k>_gripper_qpos`` (2) of a Panda arm
PROPRIO_DIM_PER_ARM = 9
#: actions per arm of the BASIC (OSC pose) controller: 6 end-effector deltas and the gripper
ACTION_DIM_PER_ARM = 7
#: robosuite's observation key of the concatenated object observables
OBJECT_STATE_KEY = "object-state"


def arm_keys(k: int) -> tuple[str, str, str]:
    """``robot<k>_eef_pos``, ``robot<k>_eef_quat``, ``robot<k>_gripper_qpos``: one Panda arm's proprioception."""
    return (f"robot{k}_eef_pos", f"robot{k}_eef_quat", f"robot{k}_gripper_qpos")


class ObjectStateLayout(NamedTuple):
    """robosuite's ``object-state`` vector of one task: its ``size`` and, per object frame, the offset of
    that object's world ``pos(3)`` followed by ``quat(4)`` (``x, y, z, w``) inside it (the poses the
    MCAP rollout logs draw). The order is robosuite 1.5's: the enabled ``"object"`` observables of the
    task's ``_setup_observables``, concatenated; ``tests/test_envs.py`` checks it against the env."""

    size: int
    poses: Mapping[str, int]


@dataclass(frozen=True)
class TaskRecipes:
    """What a recipe changes on this task, per recipe family (fields of :class:`~dm1.recipe.Recipe` by
    flag name; empty: the family's defaults). ``low_dim`` and ``image``: the MeanFlow/ReFlow/ShortCut
    presets on low-dim and image observations; ``dp`` and ``dp_image``: what a Diffusion Policy preset
    changes on top of those and of DP's own defaults (its budget on this task)."""

    low_dim: Mapping[str, object] = field(default_factory=dict)
    image: Mapping[str, object] = field(default_factory=dict)
    dp: Mapping[str, object] = field(default_factory=dict)
    dp_image: Mapping[str, object] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class TaskSpec:
    """Static description of one task.

    Attributes:
        name: dm1's name (``"lift"``...).
        env_name: robosuite environment class name.
        robots: robosuite robot names, one per arm.
        max_episode_steps: episode limit in control steps (robomimic's rollout horizon where it has one).
        low_dim_keys: robosuite observation keys concatenated (in this order) into ``observation``.
        obs_dim: the size of that concatenation (``observation`` ``[obs_dim]``; tested against the env).
        cameras: cameras robosuite offers for this task; the first is the default.
        object_state: the layout of ``object-state`` inside the observation.
        expert: the scripted expert, ``"module:Class"`` (imported when first asked for:
            :meth:`expert_class`).
        env_kwargs: extra keyword arguments for ``robosuite.make``.
        recipes: the recipe defaults on this task.
    """

    name: str
    env_name: str
    robots: tuple[str, ...]
    max_episode_steps: int
    low_dim_keys: tuple[str, ...]
    obs_dim: int
    cameras: tuple[str, ...]
    object_state: ObjectStateLayout
    expert: str
    env_kwargs: tuple[tuple[str, object], ...] = ()
    recipes: TaskRecipes = TaskRecipes()

    def observation_keys(self, obs: str = "low_dim") -> tuple[str, ...]:
        """The keys concatenated into ``observation`` in mode ``obs``: ``low_dim_keys`` for ``"low_dim"``,
        those without ``object-state`` (the arms' proprioception) for ``"image"``."""
        return (
            self.low_dim_keys
            if obs == "low_dim"
            else tuple(k for k in self.low_dim_keys if k != OBJECT_STATE_KEY)
        )

    @property
    def action_dim(self) -> int:
        """The size of an action: :data:`ACTION_DIM_PER_ARM` per arm (tested against the env)."""
        return ACTION_DIM_PER_ARM * len(self.robots)

    def observation_dim(self, obs: str = "low_dim") -> int:
        """The size of ``observation`` in mode ``obs`` (:meth:`observation_keys`; tested against the env)."""
        return self.obs_dim if obs == "low_dim" else PROPRIO_DIM_PER_ARM * len(self.robots)

    def expert_class(self) -> type:
        """The :class:`~dm1.experts.Expert` subclass named by :attr:`expert`."""
        module, _, name = self.expert.partition(":")
        return getattr(import_module(module), name)
