"""Lift: one Panda raises a cube (success: the cube more than 4 cm above the table).

The recipes' reference task: every preset's defaults are Lift's (no recipe entries here); an image
preset on Lift observes the eye-in-hand camera on the expert's clean demonstrations.
"""

from dm1.tasks.spec import ObjectStateLayout, TaskSpec, arm_keys

TASK = TaskSpec(
    name="lift",
    env_name="Lift",
    robots=("Panda",),
    max_episode_steps=400,
    low_dim_keys=(*arm_keys(0), "object-state"),
    obs_dim=19,
    cameras=("robot0_eye_in_hand", "agentview", "frontview", "birdview", "sideview", "robot0_robotview"),
    # cube_pos, cube_quat, gripper_to_cube_pos
    object_state=ObjectStateLayout(10, {"cube": 0}),
    expert="dm1.experts.lift:LiftExpert",
)
