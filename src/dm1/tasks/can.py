"""PickPlaceCan: one Panda drops a can into its bin quadrant.

Recipe defaults (``docs/results.md``): low-dim, DART-style demonstrations (the expert executes its actions
with noise of std 0.1; the demos record the clean actions): 1.00 against 0.88 at 1 NFE on held-out
evaluation seed 7, 30 000 steps each. Image, the paper's headline regime: agentview and eye-in-hand, the
two cameras of robomimic's image datasets (the proprioception does not say where the can is, and the
eye-in-hand view does not see it from the start pose's height), on the DART-style demonstrations; a CNN
per camera with 64 channels ("What the 0.64 was": 0.86 at 12 000 steps against the ViT's 0.42 at the same
step, and 1.9x its steps per second); batch 128 (the most samples per second of 32/64/128 for the ViT,
``benchmarks/image_train_cost.py``) for 12 000 steps, about 19 minutes of the 2-core CPU. Diffusion
Policy: 2 500 steps low-dim (Square's budget scaled by one training step of each network at 1 thread);
image: DP's image batch 64 and 6 200 steps, the MF + Disp image recipe's 18-29 training minutes (alone, 2
threads) at the step rate a run measured, 4.2 steps/s.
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
