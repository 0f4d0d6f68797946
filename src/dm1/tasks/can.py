"""PickPlaceCan: one Panda drops a can into its bin quadrant.

Recipe defaults: low-dim, DART-style demonstrations (the expert executes its actions with noise of std
0.1; the demos record the clean actions). Image: agentview and eye-in-hand, the two cameras of
robomimic's image datasets, on those demonstrations, a CNN per camera with 64 channels, batch 128, 12 000
steps. Diffusion Policy: 2 500 steps low-dim, 6 200 at batch 64 on images (the MF + Disp recipes'
training time at the U-Net's step rate). Why: ``docs/results.md``, "Can (low-dim)" and "Can
(images)".
"""

from dm1.tasks.spec import ObjectStateLayout, TaskRecipes, TaskSpec, arm_keys

#: the image recipe on Can (Square's takes it too): the two cameras, DART-style demonstrations, the CNN
#: and its batch
TWO_CAMERAS_CNN = {
    "cameras": ("agentview", "robot0_eye_in_hand"),
    "demo_action_noise": 0.1,
    "image_backbone": "cnn",
    "image_embed": 64,
    "batch_size": 128,
}

TASK = TaskSpec(
    name="can",
    env_name="PickPlaceCan",
    robots=("Panda",),
    max_episode_steps=400,
    low_dim_keys=(*arm_keys(0), "object-state"),
    obs_dim=23,
    cameras=("robot0_eye_in_hand", "agentview", "frontview", "birdview", "robot0_robotview"),
    # Can_to_robot0_eef_pos, Can_to_robot0_eef_quat, Can_pos, Can_quat
    object_state=ObjectStateLayout(14, {"Can": 7}),
    expert="dm1.experts.can:CanExpert",
    recipes=TaskRecipes(
        low_dim={"demo_action_noise": 0.1},
        image=TWO_CAMERAS_CNN | {"train_steps": 12_000},
        dp={"train_steps": 2_500},
        dp_image={"train_steps": 6_200, "batch_size": 64},
    ),
)
