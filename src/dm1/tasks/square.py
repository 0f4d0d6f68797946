"""NutAssemblySquare: one Panda drops the square nut over its peg.

Recipe defaults: low-dim, 34 000 steps (at most 30 minutes of training on the project's 2-core CPU) on
DART-style demonstrations (std 0.1), 2 of the 4 actions of a chunk executed before re-planning. Image:
Can's cameras, network and batch with those two changes, 48 000 steps, a checkpoint kept every 8 000 (the
success-against-training-time curve). Diffusion Policy: 3 600 steps (the MF + Disp recipe's training time
at the U-Net's step rate). Why: ``docs/results.md``, "Square (low-dim)", "Square (images)" and "Square:
against Diffusion Policy on the same data".
"""

from dm1.tasks.can import TWO_CAMERAS_CNN
from dm1.tasks.spec import ObjectStateLayout, TaskRecipes, TaskSpec, arm_keys

TASK = TaskSpec(
    name="square",
    env_name="NutAssemblySquare",
    robots=("Panda",),
    max_episode_steps=400,
    low_dim_keys=(*arm_keys(0), "object-state"),
    obs_dim=23,
    cameras=("agentview", "robot0_eye_in_hand", "frontview", "birdview", "sideview", "robot0_robotview"),
    # SquareNut_to_robot0_eef_pos, SquareNut_to_robot0_eef_quat, SquareNut_pos, SquareNut_quat
    object_state=ObjectStateLayout(14, {"SquareNut": 7}),
    expert="dm1.experts.square:SquareExpert",
    recipes=TaskRecipes(
        low_dim={"train_steps": 34_000, "demo_action_noise": 0.1, "act_steps": 2},
        image=TWO_CAMERAS_CNN | {"train_steps": 48_000, "keep_every": 8_000, "act_steps": 2},
        dp={"train_steps": 3_600},
    ),
)
