"""Camera images: one renderer for the demonstrations (replayed from their states) and the evaluation env."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from dm1.data import DatasetError
from dm1.data.render_demos import RENDER_ATTR, render_demos, rendered_cameras
from dm1.envs.camera import CameraRenderer, mujoco_state
from dm1.envs.robosuite_gym import RobosuiteGymEnv
from dm1.experts import CollectSpec, collect
from dm1.tasks import TASKS, get_task

CAMERAS = ("agentview", "robot0_eye_in_hand")


@pytest.fixture(scope="module")
def lift_demo(tmp_path_factory):
    """One low-dim Lift demonstration (with DART-style noise, so executed and recorded actions differ)."""
    from dm1.experts import ExpertConfig

    path = tmp_path_factory.mktemp("render") / "lift_low_dim.hdf5"
    collect(CollectSpec("lift", config=ExpertConfig(action_noise=0.1)), 1, path, seed=1, progress=False)
    return path


def test_replayed_images_are_what_the_evaluation_env_observes(lift_demo, tmp_path):
    """Images rendered from a demonstration's recorded states match, frame for frame, what the evaluation
    env shows when it replays the demonstration's executed actions from the same scene seed."""
    out = render_demos(lift_demo, tmp_path / "lift_image.hdf5", CAMERAS, 32, progress=False)
    assert rendered_cameras(out) == {"cameras": list(CAMERAS), "size": 32, "quality": "fast"}
    with h5py.File(out, "r") as file:
        demo = file["data/demo_0"]
        seed, actions = int(demo.attrs["seed"]), demo["executed_actions"][()]
        recorded = {c: demo[f"obs/{c}_image"][()] for c in CAMERAS}
        kwargs = json.loads(file["data"].attrs["env_args"])["env_kwargs"]
    assert kwargs["camera_names"] == list(CAMERAS) and kwargs["camera_heights"] == 32
    env = RobosuiteGymEnv(get_task("lift"), CAMERAS, 32, seed=0)
    obs, _ = env.reset(seed=seed)
    for t in range(6):
        for camera in CAMERAS:
            live = obs[f"{camera}_image"].transpose(1, 2, 0).astype(int)
            assert np.abs(live - recorded[camera][t]).mean() < 0.05, (t, camera)
        obs, *_ = env.step(actions[t])
    assert not np.array_equal(recorded["agentview"][0], recorded["agentview"][5])  # the arm moved
    env.close()


def test_render_demos_refuses_bad_input_and_leaves_nothing(lift_demo, tmp_path):
    with pytest.raises(ValueError, match="out must differ"):
        render_demos(lift_demo, lift_demo, CAMERAS, 32)
    with pytest.raises(ValueError, match="not in the model; its cameras"):
        render_demos(lift_demo, tmp_path / "bad.hdf5", ("wrist",), 32, progress=False)
    once = render_demos(lift_demo, tmp_path / "once.hdf5", ("agentview",), 16, progress=False)
    with pytest.raises(DatasetError, match="demo_0 already has images of \\['agentview'\\]"):
        render_demos(once, tmp_path / "twice.hdf5", ("agentview",), 16, progress=False)
    broken = tmp_path / "no_states.hdf5"
    with h5py.File(lift_demo, "r") as src, h5py.File(broken, "w") as dst:
        src.copy("data", dst)
        del dst["data/demo_0/states"]
    with pytest.raises(DatasetError, match=r"no_states\.hdf5: data/demo_0 has no states"):
        render_demos(broken, tmp_path / "from_broken.hdf5", ("agentview",), 16, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["no_states.hdf5", "once.hdf5"]
    assert rendered_cameras(lift_demo) is None
    with h5py.File(once, "r") as file:
        assert json.loads(file["data"].attrs[RENDER_ATTR])["cameras"] == ["agentview"]


def test_renderer_qualities_and_state_checks():
    import mujoco

    env = RobosuiteGymEnv(get_task("lift"), seed=0)
    model = env.robosuite_env.sim.model._model
    state = env.robosuite_env.sim.get_state().flatten()
    with pytest.raises(ValueError, match="unknown render quality 'ultra'"):
        CameraRenderer(model, CAMERAS, 16, "ultra")
    full = CameraRenderer(model, ("agentview",), 24, "full").render(state)["agentview"]
    fast = CameraRenderer(model, ("agentview",), 24, "fast").render(state)["agentview"]
    assert model.vis.quality.offsamples == 0
    assert full.shape == fast.shape == (24, 24, 3) and full.dtype == np.uint8
    assert 0 < np.abs(full.astype(int) - fast.astype(int)).mean() < 10  # no shadows: close, not equal
    with pytest.raises(ValueError, match=f"expected \\({1 + model.nq + model.nv},\\)"):
        mujoco_state(model, mujoco.MjData(model), state[:-1])
    env.close()


@pytest.mark.parametrize("task", sorted(TASKS))
def test_image_mode_observes_the_proprioception(task):
    spec = get_task(task)
    keys = spec.observation_keys("image")
    assert "object-state" not in keys and set(keys) < set(spec.low_dim_keys)
    assert spec.observation_dim("image") == 9 * len(spec.robots)
    assert spec.observation_keys("low_dim") == spec.low_dim_keys
