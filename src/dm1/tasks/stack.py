"""Stack: one Panda puts the red 4 cm cube (``cubeA``) on the green 5 cm cube (``cubeB``) and lets go
(success: ``cubeA`` lifted, touching ``cubeB``, not grasped). Not a robomimic task: its 400-step limit
is Lift's. The recipes take their low-dim defaults from Can's and Square's lessons: DART-style
demonstrations (std 0.1) and 2 of the 4 actions of a chunk executed before re-planning.
"""

from dm1.tasks.spec import ObjectStateLayout, TaskRecipes, TaskSpec, arm_keys

TASK = TaskSpec(
    name="stack",
    env_name="Stack",
    robots=("Panda",),
    max_episode_steps=400,
    low_dim_keys=(*arm_keys(0), "object-state"),
    obs_dim=32,
    cameras=("agentview", "robot0_eye_in_hand", "frontview", "birdview", "sideview", "robot0_robotview"),
    # cubeA_pos, cubeA_quat, cubeB_pos, cubeB_quat, cubeA_to_cubeB, gripper_to_cubeA, gripper_to_cubeB
    object_state=ObjectStateLayout(23, {"cubeA": 0, "cubeB": 7}),
    expert="dm1.experts.stack:StackExpert",
    recipes=TaskRecipes(low_dim={"demo_action_noise": 0.1, "act_steps": 2}),
)
