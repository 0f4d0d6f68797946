"""NutAssemblySquare: one Panda drops the square nut over its peg.

Recipe defaults (``docs/results.md``, "Square in 30 minutes"): low-dim, 34 000 steps, at most 30 minutes
of training on the project's 2-core CPU at MeanFlow's step rate, on DART-style demonstrations (std 0.1;
0.70 against 0.45 on clean demos at equal training time), with 2 of the 4 actions of a chunk executed
before re-planning (evaluation only: 0.94 against 0.80 at 1 NFE on the same checkpoint). Image: Can's
cameras, network and batch with the low-dim lessons (DART-style demonstrations, 2 executed actions), for
48 000 steps (about 75 minutes at Can's step rate, inside the 2-hour budget) with a checkpoint kept every
8 000 for the success-vs-training-time curve (``python studies/success_curve.py``); the step count is
the curve's budget, not a measured optimum. Diffusion Policy: 3 600 steps = 34 000 / 9.6, the two
recipes' step rates measured side by side alone (41.7 and 4.35 steps/s at 2 threads).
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
