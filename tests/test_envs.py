"""dm1.envs: specs, observation conventions, chunk execution, seeds, ParallelEnv, errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.envs.utils import check_env_specs

from dm1.data import file_obs_key
from dm1.data.normalize import MinMaxNormalizer
from dm1.envs import env_seeds, execute_chunks, make_env
from dm1.tasks import TASKS, get_task

ONE_ARM_TASKS = sorted(t for t, spec in TASKS.items() if len(spec.robots) == 1)

LIFT_OBS_DIM = 3 + 4 + 2 + 10  # eef pos, eef quat, gripper qpos, object-state (cube pos, quat, rel pos)
ACTION_DIM = 7


class ChunkPolicy(nn.Module):
    """Random chunks ``[*B, H, 7]`` in [-1, 1]; counts its calls."""

    def __init__(self, chunk_len: int = 4) -> None:
        super().__init__()
        self.chunk_len, self.calls = chunk_len, 0

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        self.calls += 1
        return torch.rand(*observation.shape[:-2], self.chunk_len, ACTION_DIM) * 2 - 1


def chunk_policy(chunk_len: int = 4) -> TensorDictModule:
    return TensorDictModule(ChunkPolicy(chunk_len), in_keys=["observation"], out_keys=["action"])


@pytest.fixture(scope="module")
def lift_env():
    env = make_env("lift", max_episode_steps=10, seed=3)
    yield env
    env.close()


def test_specs_and_low_dim_observation(lift_env):
    check_env_specs(lift_env)
    td = lift_env.reset()
    assert td["observation"].shape == (1, LIFT_OBS_DIM)
    assert td["observation"].dtype == torch.float32
    assert td["success"].dtype == torch.bool and td["is_init"].all()
    assert lift_env.action_spec.shape == (ACTION_DIM,)


def test_observation_is_low_dim_keys_in_order():
    env = make_env("lift", max_episode_steps=5, seed=11)
    obs = env.reset()["observation"][0]
    raw = env.base_env._env.robosuite_env._get_observations(force_update=True)
    expected = np.concatenate([raw[k] for k in get_task("lift").low_dim_keys]).astype(np.float32)
    np.testing.assert_allclose(obs.numpy(), expected, atol=1e-6)
    env.close()


def test_reset_observation_has_relative_entries():
    """robosuite's raw reset observation zeroes Can_pos etc.; ours is recomputed."""
    env = make_env("can", max_episode_steps=5, seed=0)
    obs = env.reset()["observation"][0]
    assert obs[9:12].abs().sum() > 0  # object-state starts with Can_pos
    env.close()


def test_normalizer_maps_observation_and_action():
    low, high = -2 * torch.ones(LIFT_OBS_DIM), 2 * torch.ones(LIFT_OBS_DIM)
    norm = MinMaxNormalizer(
        {"observation": (low, high), "action": (-0.5 * torch.ones(7), 0.5 * torch.ones(7))}
    )
    raw_env, env = (
        make_env("lift", max_episode_steps=5, seed=4),
        make_env("lift", max_episode_steps=5, seed=4, normalizer=norm),
    )
    raw, normed = raw_env.reset()["observation"], env.reset()["observation"]
    torch.testing.assert_close(normed, raw / 2)
    check_env_specs(env)
    assert torch.equal(env.action_spec.space.high, torch.ones(7))
    td = env.reset().set("action", torch.ones(7))
    transformed = env.transform.inv(td.clone())
    torch.testing.assert_close(transformed["action"], 0.5 * torch.ones(7))
    raw_env.close()
    env.close()


def test_obs_history_repeats_first_frame():
    env = make_env("lift", max_episode_steps=6, seed=5, obs_horizon=3)
    check_env_specs(env)
    td = env.rollout(3, break_when_any_done=False)
    first = td[0]["observation"]
    assert first.shape == (3, LIFT_OBS_DIM)
    assert torch.equal(first[0], first[2])
    # the newest frame is last: the next observation's history is shifted by one
    assert torch.equal(td[0]["next", "observation"][:2], first[1:])
    env.close()


def test_image_observation_upright_and_proprioception_only():
    """The camera image is close to robosuite's own render of the same state (OpenGL: upside down)
    flipped upright, and far from it unflipped (the fresh model's cube may differ in size, and the fast
    quality draws no shadows); the observation is the arm's 9 proprioceptive values."""
    env = make_env("lift", obs="image", cameras=["agentview"], image_size=32, max_episode_steps=4, seed=6)
    check_env_specs(env)
    td = env.reset()
    image = td["agentview_image"]
    assert image.shape == (1, 3, 32, 32) and image.dtype == torch.uint8
    assert td["observation"].shape == (1, get_task("lift").observation_dim("image")) == (1, 9)
    from dm1.envs.robosuite_import import make_robosuite

    state = env.base_env._env.robosuite_env.sim.get_state().flatten()
    robosuite_cameras = make_robosuite(get_task("lift"), ("agentview",), 32, seed=6)  # robosuite's renderer
    robosuite_cameras.reset()
    robosuite_cameras.sim.set_state_from_flattened(state)
    robosuite_cameras.sim.forward()
    render = robosuite_cameras.sim.render(camera_name="agentview", width=32, height=32).astype(int)
    robosuite_cameras.close()
    ours = image[0].permute(1, 2, 0).numpy().astype(int)
    upright, upside_down = np.abs(ours - render[::-1]).mean(), np.abs(ours - render).mean()
    assert 3 * upright < upside_down, (upright, upside_down)
    env.close()


def test_success_terminates_and_horizon_truncates(lift_env):
    td = lift_env.rollout(25, break_when_any_done=False)
    done = td["next", "done"].squeeze(-1)
    assert done.nonzero().squeeze(-1).tolist() == [9, 19]
    assert td["next", "truncated"].squeeze(-1)[done].all()
    assert td["next", "step_count"].squeeze(-1)[9] == 10
    gym_env = lift_env.base_env._env
    gym_env.robosuite_env._check_success = lambda: True
    try:
        lift_env.reset()
        step = lift_env.rand_step(lift_env.reset())
    finally:
        del gym_env.robosuite_env._check_success
    assert step["next", "success"].item() and step["next", "terminated"].item()


@pytest.mark.parametrize("act_steps", [4, 3, 1])
def test_chunks_execute_act_steps_per_plan(lift_env, act_steps):
    policy = chunk_policy(chunk_len=4)
    run = execute_chunks(policy, lift_env, act_steps)
    assert (run.chunk_len, run.act_steps) == (4, act_steps)
    policy.module.calls = 0
    td = run.env.rollout(25, run.actor, break_when_any_done=False)
    # episodes of 10 steps: re-plan at steps 0, a, 2a, ... of each episode
    per_episode = [len(range(0, n, act_steps)) for n in (10, 10, 5)]
    assert policy.module.calls == sum(per_episode)
    assert td["action"].shape == (25, ACTION_DIM)
    # within a plan, executed actions are the chunk's first act_steps entries
    chunk = td["action_orig"][0]
    torch.testing.assert_close(td["action"][:act_steps], chunk[:act_steps])


def test_collector_executes_chunks_that_contain_zeros(lift_env):
    """Regression: torchrl's Collector dropped a cached chunk with any 0 in it (num_envs=1)."""

    def plan(observation):
        chunk = torch.zeros(*observation.shape[:-2], 4, ACTION_DIM)
        chunk[..., 2] = -0.2
        return chunk

    run = execute_chunks(TensorDictModule(plan, in_keys=["observation"], out_keys=["action"]), lift_env, 2)
    collector = Collector(run.env, run.actor, frames_per_batch=8, total_frames=8)
    batch = next(iter(collector))
    collector.shutdown()
    torch.testing.assert_close(batch["action"][:, 2], torch.full((8,), -0.2))
    assert (batch["action"][:, [0, 1, 3, 4, 5, 6]] == 0).all()


def test_chunk_errors(lift_env):
    with pytest.raises(ValueError, match=r"act_steps must be in \[1, 4\]"):
        execute_chunks(chunk_policy(4), lift_env, 5)
    flat = TensorDictModule(
        lambda o: torch.zeros(*o.shape[:-2], 7), in_keys=["observation"], out_keys=["action"]
    )
    with pytest.raises(ValueError, match="must be \\[\\*B, H, action_dim\\]"):
        execute_chunks(flat, lift_env)


def test_seeds_distinct_and_reproducible():
    assert env_seeds(7, 3) == [7, 8, 9]
    first = [make_env("lift", max_episode_steps=5, seed=s).reset()["observation"] for s in (1, 1, 2)]
    torch.testing.assert_close(first[0], first[1])
    assert not torch.allclose(first[0], first[2])
    env = make_env("lift", max_episode_steps=5, seed=1)
    again = [env.reset()["observation"] for _ in range(2)]
    assert not torch.allclose(again[0], again[1])  # the scene changes between episodes
    torch.testing.assert_close(env.reset(seed=1)["observation"], first[0])  # reset(seed) restarts
    env.close()


def test_parallel_env_two_workers_matches_single_envs():
    env = make_env("lift", num_envs=2, max_episode_steps=10, seed=20)
    try:
        starts = env.reset()["observation"]
        check_env_specs(env)
        assert env.batch_size == (2,)
        policy = chunk_policy(chunk_len=4)
        run = execute_chunks(policy, env, act_steps=2)
        policy.module.calls = 0
        td = run.env.rollout(12, run.actor, break_when_any_done=False)
        assert td.shape == (2, 12)
        # plans at steps 0, 2, 4, 6, 8 and at the reset after step 10 (both envs in one call)
        assert policy.module.calls == 6
        assert td["next", "done"].squeeze(-1)[:, 9].all()
    finally:
        env.close()
    for i, seed in enumerate(env_seeds(20, 2)):
        single = make_env("lift", max_episode_steps=10, seed=seed)
        torch.testing.assert_close(single.reset()["observation"], starts[i])
        single.close()


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"task": "door"}, KeyError, "valid tasks: \\['can', 'lift', 'square', 'stack', 'transport'\\]"),
        ({"task": "lift", "obs": "rgb"}, ValueError, "valid: \\['low_dim', 'image'\\]"),
        (
            {"task": "lift", "obs": "image", "cameras": ["wrist"]},
            ValueError,
            "valid: \\['robot0_eye_in_hand'",
        ),
        ({"task": "lift", "cameras": ["agentview"]}, ValueError, "need obs='image'"),
        ({"task": "lift", "obs_horizon": 0}, ValueError, "obs_horizon must be >= 1"),
    ],
)
def test_invalid_arguments(kwargs, error, match):
    with pytest.raises(error, match=match):
        make_env(**kwargs)


def test_normalizer_needs_both_keys():
    norm = MinMaxNormalizer({"observation": (torch.zeros(LIFT_OBS_DIM), torch.ones(LIFT_OBS_DIM))})
    with pytest.raises(ValueError, match="lacks statistics for \\['action'\\]"):
        make_env("lift", normalizer=norm)


@pytest.mark.parametrize("task", ONE_ARM_TASKS)
def test_demonstration_and_evaluation_envs_agree_on_a_seed(task):
    """The experts' env (dm1.experts.envs) and the evaluation env give the same first observation and
    MuJoCo state for the same scene seed (both reload the model at every reset, so model-level randomness
    such as Lift's cube size is drawn alike), whatever episodes the evaluation env ran before."""
    from dm1.envs.robosuite_gym import RobosuiteGymEnv
    from dm1.experts.envs import make_expert_env, reset_with_seed

    spec = get_task(task)
    expert_env, eval_env = make_expert_env(task), RobosuiteGymEnv(spec, seed=0)
    for seed in (3, 17, 3):
        raw = reset_with_seed(expert_env, seed)
        demo_first = np.concatenate([np.asarray(raw[k], np.float32).ravel() for k in spec.low_dim_keys])
        np.testing.assert_array_equal(demo_first, eval_env.reset(seed=seed)[0]["observation"])
        np.testing.assert_array_equal(
            expert_env.sim.get_state().flatten(), eval_env.robosuite_env.sim.get_state().flatten()
        )
    expert_env.close()
    eval_env.close()


@pytest.mark.parametrize(("task", "seed"), [("lift", 5), ("transport", 6)])
def test_expert_demonstration_replays_through_the_evaluation_env(task, seed):
    """A demonstration's actions (Lift; Transport, both arms), played open loop in the evaluation env
    reset to the demonstration's seed, reproduce its observations step for step and its success."""
    from dm1.envs.robosuite_gym import RobosuiteGymEnv
    from dm1.experts import make_expert, make_expert_env
    from dm1.experts.rollout import run_episode

    spec = get_task(task)
    expert_env = make_expert_env(task)
    episode = run_episode(expert_env, make_expert(task, expert_env), seed, spec.low_dim_keys, 5)
    expert_env.close()
    assert episode.success
    demo_obs = np.concatenate(
        [episode.obs[file_obs_key(k)].reshape(episode.num_samples + 1, -1) for k in spec.low_dim_keys], axis=1
    ).astype(np.float32)

    eval_env = RobosuiteGymEnv(spec, seed=99)
    obs, _ = eval_env.reset(seed=seed)
    np.testing.assert_array_equal(obs["observation"], demo_obs[0])
    for t, action in enumerate(episode.actions):
        obs, _, success, _, _ = eval_env.step(action)
        np.testing.assert_allclose(obs["observation"], demo_obs[t + 1], atol=1e-5, err_msg=f"step {t}")
    assert success
    eval_env.close()


@pytest.mark.parametrize("task", sorted(TASKS))
def test_task_obs_dim_is_what_the_env_observes(task):
    from dm1.envs.robosuite_gym import RobosuiteGymEnv

    env = RobosuiteGymEnv(get_task(task))
    assert env.observation_space["observation"].shape == (get_task(task).obs_dim,)
    assert env.action_space.shape == (get_task(task).action_dim,)
    env.close()


@pytest.mark.parametrize("task", sorted(TASKS))
def test_object_state_layout_is_where_the_env_puts_each_pose(task):
    """The spec's object-state layout (what the MCAP logs draw) against robosuite's own observables: its
    size, and each logged frame's ``<frame>_pos`` and ``<frame>_quat`` at the layout's offsets."""
    from dm1.experts.envs import make_expert_env, reset_with_seed

    layout = get_task(task).object_state
    env = make_expert_env(task)
    obs = reset_with_seed(env, 3)
    env.close()
    object_state = obs["object-state"]
    assert object_state.shape == (layout.size,)
    for frame, start in layout.poses.items():
        np.testing.assert_array_equal(object_state[start : start + 3], obs[f"{frame}_pos"], err_msg=frame)
        np.testing.assert_array_equal(
            object_state[start + 3 : start + 7], obs[f"{frame}_quat"], err_msg=frame
        )
