"""The four RoboMimic tasks dm1 knows, as robosuite environments (shared by envs, experts, data, eval).

Each :class:`TaskSpec` names robosuite's environment, the robots, robomimic's rollout horizon (control
steps), the low-dim observation keys in the order they are concatenated into ``observation``, and the
default camera for image policies.

Observation modes (:meth:`TaskSpec.observation_keys`): ``"low_dim"`` observes ``low_dim_keys`` (the arms'
proprioception and ``object-state``); ``"image"`` observes the cameras and the proprioception only, as
robomimic's image datasets do: where the objects are must come from the pixels.
"""

from __future__ import annotations

from dataclasses import dataclass
from difflib import get_close_matches

__all__ = ["ACTION_DIM_PER_ARM", "PROPRIO_DIM_PER_ARM", "TASKS", "TaskSpec", "get_task"]

#: ``robot<k>_eef_pos`` (3) + ``robot<k>_eef_quat`` (4) + ``robot<k>_gripper_qpos`` (2) of a Panda arm
PROPRIO_DIM_PER_ARM = 9
#: actions per arm of the BASIC (OSC pose) controller: 6 end-effector deltas and the gripper
ACTION_DIM_PER_ARM = 7
_OBJECT_KEY = "object-state"


@dataclass(frozen=True)
class TaskSpec:
    """Static description of one task.

    Attributes:
        name: dm1's name (``"lift"``...).
        env_name: robosuite environment class name.
        robots: robosuite robot names, one per arm.
        max_episode_steps: episode limit: robomimic's rollout horizon in control steps.
        low_dim_keys: robosuite observation keys concatenated (in this order) into ``observation``.
        obs_dim: the size of that concatenation (``observation`` ``[obs_dim]``; tested against the env).
        cameras: cameras robosuite offers for this task; the first is the default.
        env_kwargs: extra keyword arguments for ``robosuite.make``.
    """

    name: str
    env_name: str
    robots: tuple[str, ...]
    max_episode_steps: int
    low_dim_keys: tuple[str, ...]
    obs_dim: int
    cameras: tuple[str, ...]
    env_kwargs: tuple[tuple[str, object], ...] = ()

    def observation_keys(self, obs: str = "low_dim") -> tuple[str, ...]:
        """The keys concatenated into ``observation`` in mode ``obs``: ``low_dim_keys`` for ``"low_dim"``,
        those without ``object-state`` (the arms' proprioception) for ``"image"``."""
        return (
            self.low_dim_keys if obs == "low_dim" else tuple(k for k in self.low_dim_keys if k != _OBJECT_KEY)
        )

    @property
    def action_dim(self) -> int:
        """The size of an action: :data:`ACTION_DIM_PER_ARM` per arm (tested against the env)."""
        return ACTION_DIM_PER_ARM * len(self.robots)

    def observation_dim(self, obs: str = "low_dim") -> int:
        """The size of ``observation`` in mode ``obs`` (:meth:`observation_keys`; tested against the env)."""
        return self.obs_dim if obs == "low_dim" else PROPRIO_DIM_PER_ARM * len(self.robots)


_ARM0 = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")
_ARM1 = ("robot1_eef_pos", "robot1_eef_quat", "robot1_gripper_qpos")

TASKS: dict[str, TaskSpec] = {
    "lift": TaskSpec(
        "lift",
        "Lift",
        ("Panda",),
        400,
        (*_ARM0, "object-state"),
        19,
        ("robot0_eye_in_hand", "agentview", "frontview", "birdview", "sideview", "robot0_robotview"),
    ),
    "can": TaskSpec(
        "can",
        "PickPlaceCan",
        ("Panda",),
        400,
        (*_ARM0, "object-state"),
        23,
        ("robot0_eye_in_hand", "agentview", "frontview", "birdview", "robot0_robotview"),
    ),
    "square": TaskSpec(
        "square",
        "NutAssemblySquare",
        ("Panda",),
        400,
        (*_ARM0, "object-state"),
        23,
        ("agentview", "robot0_eye_in_hand", "frontview", "birdview", "sideview", "robot0_robotview"),
    ),
    "transport": TaskSpec(
        "transport",
        "TwoArmTransport",
        ("Panda", "Panda"),
        700,
        (*_ARM0, *_ARM1, "object-state"),
        59,
        (
            "shouldercamera0",
            "shouldercamera1",
            "robot0_eye_in_hand",
            "robot1_eye_in_hand",
            "frontview",
            "birdview",
            "agentview",
            "sideview",
        ),
        (("env_configuration", "opposed"),),
    ),
}


def get_task(name: str) -> TaskSpec:
    """The :class:`TaskSpec` called ``name``; a ``KeyError`` suggesting the closest name otherwise."""
    try:
        return TASKS[name]
    except (KeyError, TypeError):
        close = get_close_matches(str(name), list(TASKS), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise KeyError(f"unknown task {name!r}{hint}; valid tasks: {sorted(TASKS)}") from None
