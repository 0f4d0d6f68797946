"""TwoArmTransport: two opposed Pandas hand a hammer from one bin to the other (the lid lifted, the
trash cleared).

Recipe defaults: Square's (DART-style demonstrations, 2 executed actions) on 100 demonstrations, 40 000
steps, and a condition MLP twice as wide (59 -> 256 -> 128). Diffusion Policy: 3 900 steps. Why:
``docs/results.md``, "Transport (low-dim)".
"""

from dm1.tasks.spec import ObjectStateLayout, TaskRecipes, TaskSpec, arm_keys

TASK = TaskSpec(
    name="transport",
    env_name="TwoArmTransport",
    robots=("Panda", "Panda"),
    max_episode_steps=700,
    low_dim_keys=(*arm_keys(0), *arm_keys(1), "object-state"),
    obs_dim=59,
    cameras=(
        "shouldercamera0",
        "shouldercamera1",
        "robot0_eye_in_hand",
        "robot1_eye_in_hand",
        "frontview",
        "birdview",
        "agentview",
        "sideview",
    ),
    # payload_pos/quat, trash_pos/quat, lid_handle_pos/quat, target_bin_pos, trash_bin_pos,
    # payload_in_target_bin, trash_in_trash_bin, gripper0_to_payload, gripper0_to_lid_handle,
    # gripper1_to_payload, gripper1_to_trash (the bins have no orientation and are not logged)
    object_state=ObjectStateLayout(41, {"payload": 0, "trash": 7, "lid_handle": 14}),
    expert="dm1.experts.transport:TransportExpert",
    env_kwargs=(("env_configuration", "opposed"),),
    recipes=TaskRecipes(
        low_dim={
            "demos": 100,
            "train_steps": 40_000,
            "demo_action_noise": 0.1,
            "act_steps": 2,
            "cond_hidden": 256,
            "cond_dim": 128,
        },
        dp={"train_steps": 3_900},
    ),
)
