"""Scripted experts: success on seeded scenes, knobs, seeds, and the robomimic file the CLI writes."""

from __future__ import annotations

import importlib
import json

import h5py
import numpy as np
import pytest

from dm1.experts import (
    CollectSpec,
    ExpertConfig,
    collect,
    demo_seed,
    make_expert,
    make_expert_env,
    reset_with_seed,
    run_episode,
)
from dm1.experts.__main__ import main
from dm1.experts.geometry import finger_angle, quat_to_mat, yaw_of_quat
from dm1.experts.seeds import expert_rng
from dm1.tasks import TASKS, get_task
from dm1.utils.seeds import EVAL_SEED_OFFSET


@pytest.fixture(scope="module")
def envs():
    """One low-dim env + expert per single-arm task, shared by the tests of this module."""
    built = {}

    def get(task: str, config: ExpertConfig | None = None):
        if task not in built:
            env = make_expert_env(task)
            built[task] = (env, make_expert(task, env))
        env, expert = built[task]
        if config is not None:
            expert = make_expert(task, env, config)
        return env, expert

    return get


def _roll(envs, task: str, seed: int, config: ExpertConfig | None = None):
    env, expert = envs(task, config)
    return run_episode(env, expert, seed, get_task(task).low_dim_keys, steps_after_success=2)


@pytest.mark.parametrize("task", sorted(t for t, spec in TASKS.items() if len(spec.robots) == 1))
@pytest.mark.parametrize("episode", [0, 1])
def test_expert_succeeds(envs, task, episode):
    result = _roll(envs, task, demo_seed(7, episode))
    assert result.success
    assert result.num_samples < get_task(task).max_episode_steps
    assert np.all(np.abs(result.actions) <= 1.0)


def test_lift_grasp_yaw_is_multimodal(envs):
    """Seeds whose knobs pick different cube grasps close the fingers across different face pairs."""
    env, expert = envs("lift")
    halves = {}
    for seed in range(10):
        assert _roll(envs, "lift", seed).success
        obs = env._get_observations(force_update=True)
        phi = finger_angle(quat_to_mat(obs["robot0_eef_quat_site"])) % np.pi
        wanted = yaw_of_quat(obs["cube_quat"]) % (np.pi / 2) + expert.yaw_mode * np.pi / 2
        error = (phi - wanted + np.pi / 2) % np.pi - np.pi / 2
        assert abs(error) < 0.1  # the grasp the knob asked for, up to the gripper's 180-deg symmetry
        halves[expert.yaw_mode] = phi
        if len(halves) == 2:
            break
    assert set(halves) == {0, 1}


def test_unimodal_config_fixes_knobs(envs):
    env, expert = envs("can", ExpertConfig(multimodal=False))
    draws = set()
    for seed in range(3):
        reset_with_seed(env, seed)
        expert.reset(np.random.default_rng(seed))
        draws.add((expert.phi, expert.carry_z, tuple(expert.goal), expert.servos[0].gain))
    assert len(draws) == 1
    _, multimodal = envs("can")
    phis = set()
    for seed in range(3):
        multimodal.reset(np.random.default_rng(seed))
        phis.add(multimodal.phi)
    assert len(phis) == 3


def test_transport_first_phases_follow_the_observation():
    """At reset robot0's phase is "grasp the lid" and robot1's "grasp the trash cube"; 14-dim action."""
    from dm1.experts.geometry import yaw_of_quat
    from dm1.experts.servo import ArmState
    from dm1.experts.transport import _grasp_from_above

    env = make_expert_env("transport")
    expert = make_expert("transport", env)
    obs = reset_with_seed(env, demo_seed(0, 0))
    expert.reset(np.random.default_rng(0))
    lid_cmd, trash_cmd = expert.commands(obs)
    arm0 = ArmState.from_obs(obs, 0)
    lid_rot = expert._rot(0, expert._finger_angle(0, yaw_of_quat(obs["lid_handle_quat"])))
    expected0 = _grasp_from_above(arm0, obs["lid_handle_pos"], lid_rot, 0.02, expert.plans[0])
    np.testing.assert_allclose(lid_cmd.pos, expected0.pos)
    assert lid_cmd.grip == trash_cmd.grip == -1.0
    assert np.linalg.norm(trash_cmd.pos[:2] - obs["trash_pos"][:2]) < 0.035  # hover over the cube
    action = expert.act(obs)
    assert action.shape == (14,) and np.all(np.abs(action) <= 1.0)
    env.close()


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="speed_range"):
        ExpertConfig(speed_range=(0.8, 0.5))
    with pytest.raises(ValueError, match="goal_jitter"):
        ExpertConfig(goal_jitter=0.5)


def test_seed_ranges_are_disjoint():
    assert demo_seed(0, 0) == 0
    assert demo_seed(99, 9999) == EVAL_SEED_OFFSET - 1
    with pytest.raises(ValueError):
        demo_seed(100, 0)
    with pytest.raises(ValueError):
        demo_seed(0, -1)


def test_reset_with_seed_is_reproducible(envs):
    env, _ = envs("square")
    reset_with_seed(env, 3)
    first = env.sim.get_state().flatten()
    reset_with_seed(env, 4)
    other = env.sim.get_state().flatten()
    reset_with_seed(env, 3)
    np.testing.assert_array_equal(env.sim.get_state().flatten(), first)
    assert not np.array_equal(first, other)


def test_cli_writes_robomimic_file(tmp_path):
    out = tmp_path / "lift.hdf5"
    assert main(["--task", "lift", "--episodes", "3", "--out", str(out), "--seed", "1"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lift.hdf5"]
    with h5py.File(out, "r") as f:
        data = f["data"]
        names = sorted(data)
        assert names == ["demo_0", "demo_1", "demo_2"]
        env_args = json.loads(data.attrs["env_args"])
        assert env_args["env_name"] == "Lift" and env_args["type"] == 1
        assert env_args["env_kwargs"]["control_freq"] == 20 and env_args["env_kwargs"]["horizon"] == 400
        total = 0
        for name in names:
            demo = data[name]
            n = int(demo.attrs["num_samples"])
            total += n
            assert demo["actions"].shape == (n, 7) and demo["actions"].dtype == np.float64
            assert demo["rewards"].shape == (n,) and demo["dones"].shape == (n,)
            assert demo["dones"][-1] == 1 and demo["dones"][:-1].sum() == 0
            assert demo["states"].shape[0] == n
            assert "<mujoco" in demo.attrs["model_file"]
            keys = {"robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"}
            assert set(demo["obs"]) == keys and set(demo["next_obs"]) == keys
            assert demo["obs/object"].shape == (n, 10)
            np.testing.assert_array_equal(
                demo["obs/robot0_eef_pos"][1:], demo["next_obs/robot0_eef_pos"][:-1]
            )
        assert data.attrs["total"] == total
        train = [n.decode() for n in f["mask/train"][()]]
        valid = [n.decode() for n in f["mask/valid"][()]]
        assert sorted(train + valid) == names and len(valid) == 1


def test_cli_image_obs(tmp_path):
    out = tmp_path / "lift_img.hdf5"
    argv = ["--task", "lift", "--episodes", "1", "--out", str(out), "--obs", "image"]
    assert main([*argv, "--cameras", "agentview", "--image-size", "32"]) == 0
    with h5py.File(out, "r") as f:
        demo = f["data/demo_0"]
        n = int(demo.attrs["num_samples"])
        image = demo["obs/agentview_image"]
        assert image.shape == (n, 32, 32, 3) and image.dtype == np.uint8
        assert json.loads(f["data"].attrs["env_args"])["env_kwargs"]["camera_names"] == ["agentview"]
        assert "next_obs/agentview_image" not in demo  # no state after the last step to render
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lift_img.hdf5"]  # the low-dim pass is gone


def test_parallel_collection_matches_serial(tmp_path):
    spec = CollectSpec("lift")
    collect(spec, 2, tmp_path / "serial.hdf5", seed=2, workers=1, progress=False)
    collect(spec, 2, tmp_path / "parallel.hdf5", seed=2, workers=2, progress=False)
    with h5py.File(tmp_path / "serial.hdf5", "r") as a, h5py.File(tmp_path / "parallel.hdf5", "r") as b:
        for name in ("demo_0", "demo_1"):
            np.testing.assert_array_equal(a[f"data/{name}/actions"][()], b[f"data/{name}/actions"][()])


@pytest.mark.parametrize("error", [RuntimeError, KeyboardInterrupt])
def test_interrupted_run_leaves_no_file(tmp_path, monkeypatch, error):
    collect_module = importlib.import_module("dm1.experts.collect")

    calls = []

    def failing(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise error("stop")
        return run_episode(*args, **kwargs)

    monkeypatch.setattr(collect_module, "run_episode", failing)
    with pytest.raises(error):
        collect(CollectSpec("lift"), 3, tmp_path / "lift.hdf5", progress=False)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--task", "door"], "valid tasks"),
        (["--task", "lift", "--obs", "image", "--cameras", "nope"], "valid:"),
        (["--task", "lift", "--episodes", "0"], "must be >= 1, got 0"),
    ],
)
def test_cli_errors(tmp_path, capsys, argv, message):
    defaults = {"--episodes": "1", "--out": str(tmp_path / "x.hdf5")}
    for flag, value in defaults.items():
        if flag not in argv:
            argv = [*argv, flag, value]
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_reset_observation_has_no_zeroed_relative_entries():
    """robosuite's reset() zeroes relative observables; demonstrations must start from the real ones."""
    from dm1.experts import make_expert_env as make_robosuite_env
    from dm1.experts import reset_with_seed

    env = make_robosuite_env("lift")
    obs = reset_with_seed(env, 3)
    assert np.abs(obs["gripper_to_cube_pos"]).sum() > 0
    np.testing.assert_allclose(obs["object-state"], env._get_observations(force_update=True)["object-state"])


def test_transport_approaches_objects_in_bins_from_straight_above():
    """Far from the grasp point a low gripper rises straight up, a high one travels at the walls'
    clearance height; within 3 cm in xy the ordinary grasp rule takes over (no diagonal descent)."""
    from dm1.experts.geometry import top_down_grasp
    from dm1.experts.primitives import GraspPlan, grasp_command
    from dm1.experts.servo import ArmState
    from dm1.experts.transport import _ABOVE_XY, _CLEAR_Z, _grasp_from_above

    rot, plan = top_down_grasp(0.0), GraspPlan(hover=0.08, detour=np.zeros(2))
    grasp = np.array([0.2, -0.45, 0.83])
    low = ArmState(np.array([-0.2, -0.45, 0.9]), rot, 0.08)
    up = _grasp_from_above(low, grasp, rot, 0.03, plan)
    np.testing.assert_allclose(up.pos, [-0.2, -0.45, _CLEAR_Z])
    high = ArmState(np.array([-0.2, -0.45, 1.1]), rot, 0.08)
    across = _grasp_from_above(high, grasp, rot, 0.03, plan)
    np.testing.assert_allclose(across.pos, [0.2, -0.45, _CLEAR_Z])
    near = ArmState(grasp + np.array([0.9 * _ABOVE_XY, 0.0, 0.2]), rot, 0.08)
    ordinary = grasp_command(near, grasp, rot, 0.03, plan)
    np.testing.assert_allclose(_grasp_from_above(near, grasp, rot, 0.03, plan).pos, ordinary.pos)
    assert ordinary.pos[2] < _CLEAR_Z  # the descent to the hover point starts only above the object


def test_action_noise_perturbs_what_runs_and_records_the_experts_labels(envs):
    """DART-style demonstrations: the env executes action + noise on the arm dims, the demo records the
    expert's action for each visited state, the same seed gives the same noise, and the knobs and scene
    are those of the noise-free episode."""
    env, expert = envs("square")
    keys = get_task("square").low_dim_keys
    seed = demo_seed(3, 0)
    clean = run_episode(env, expert, seed, keys, steps_after_success=2)
    noisy = run_episode(env, expert, seed, keys, steps_after_success=2, action_noise=0.1)
    again = run_episode(env, expert, seed, keys, steps_after_success=2, action_noise=0.1)
    np.testing.assert_array_equal(clean.executed_actions, clean.actions)
    np.testing.assert_array_equal(noisy.executed_actions, again.executed_actions)
    np.testing.assert_array_equal(noisy.obs["object"][0], clean.obs["object"][0])  # the same scene
    step = noisy.executed_actions - noisy.actions
    assert np.all(step[:, 6] == 0) and 0.05 < np.abs(step[:, :6]).mean() < 0.1  # grippers untouched
    assert np.all(np.abs(noisy.executed_actions) <= 1.0)
    # the recorded label is the expert's action for the state it saw
    expert.reset(expert_rng(seed))
    first = reset_with_seed(env, seed)
    np.testing.assert_array_equal(noisy.actions[0], expert.act(first))
    with pytest.raises(ValueError, match="action_noise"):
        ExpertConfig(action_noise=0.9)


def test_cli_action_noise_stores_what_the_env_executed(tmp_path):
    out = tmp_path / "lift_noisy.hdf5"
    assert main(["--task", "lift", "--episodes", "1", "--out", str(out), "--action-noise", "0.1"]) == 0
    with h5py.File(out, "r") as f:
        demo = f["data/demo_0"]
        executed, actions = demo["executed_actions"][()], demo["actions"][()]
        assert executed.shape == actions.shape and not np.array_equal(executed, actions)
    clean = tmp_path / "lift.hdf5"
    assert main(["--task", "lift", "--episodes", "1", "--out", str(clean)]) == 0
    with h5py.File(clean, "r") as f:
        assert "executed_actions" not in f["data/demo_0"]  # noise-free files keep robomimic's layout
