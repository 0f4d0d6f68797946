"""dm1.rollout_log.EpisodeRecorder: evaluate() episodes written to MCAP and read back."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch
from PIL import Image
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase

from dm1.data.normalize import MinMaxNormalizer
from dm1.eval import Episode, EvalSetup, evaluate
from dm1.rollout_log import EpisodeRecorder, read_mcap, read_mcap_metadata
from dm1.rollout_log.episodes import observation_pose_slices
from dm1.tasks import TASKS, get_task

CHUNK, ACTION_DIM, OBS_DIM, HORIZON, NFE = 4, 7, 19, 12, 3
STEP_NS = 50_000_000  # 1 / 20 Hz


class RandomChunkPolicy(TensorDictModuleBase):
    """Writes a uniform random ``"action"`` chunk ``[*B, 4, 7]`` in ``[-1, 1]``; has an NFE attribute."""

    in_keys, out_keys = ["observation"], ["action"]

    def __init__(self) -> None:
        super().__init__()
        self.nfe = 1

    def forward(self, tensordict):
        batch = tensordict["observation"].shape[:-2]
        return tensordict.set("action", torch.rand(*batch, CHUNK, ACTION_DIM) * 2 - 1)


def lift_normalizer() -> MinMaxNormalizer:
    """Plausible lift ranges; asymmetric action bounds so that a missing denormalisation shows."""
    obs_low, obs_high = -1.5 * torch.ones(OBS_DIM), 1.5 * torch.ones(OBS_DIM)
    obs_low[:3], obs_high[:3] = torch.tensor([-0.3, -0.3, 0.8]), torch.tensor([0.3, 0.3, 1.2])
    return MinMaxNormalizer(
        {
            "observation": (obs_low, obs_high),
            "action": (-0.5 * torch.ones(ACTION_DIM), torch.ones(ACTION_DIM)),
        }
    )


def values(topics, topic, field):
    return [message[field] for _, message in topics[topic]]


def assert_stamped_per_step(topics, topic, steps):
    assert [time for time, _ in topics[topic]] == [t * STEP_NS for t in steps], topic


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Three lift episodes of 12 steps; the recorder keeps the first two."""
    out = tmp_path_factory.mktemp("episodes")
    norm = lift_normalizer()
    recorder = EpisodeRecorder(out / "mcap", "lift", normalizer=norm, method="random", nfe=NFE)
    episodes = []

    def callback(episode):
        episodes.append(episode)
        recorder(episode)

    evaluate(
        RandomChunkPolicy(),
        EvalSetup(
            "lift",
            episodes=3,
            num_envs=1,
            nfe=NFE,
            normalizer=norm,
            max_episode_steps=HORIZON,
            method="random",
        ),
        episode_callback=callback,
    )
    return recorder, episodes, norm


def test_recorder_writes_the_first_episodes(recorded):
    recorder, episodes, _ = recorded
    assert len(episodes) == 3
    assert [p.name for p in recorder.paths] == ["lift_env0_ep0.mcap", "lift_env0_ep1.mcap"]
    assert sorted(p.name for p in recorder.out_dir.iterdir()) == ["lift_env0_ep0.mcap", "lift_env0_ep1.mcap"]


def test_metadata(recorded):
    recorder, episodes, _ = recorded
    for path, episode in zip(recorder.paths, episodes, strict=False):
        meta = read_mcap_metadata(path)
        assert meta["dm1.user"] == {
            "task": "lift",
            "method": "random",
            "nfe": str(NFE),
            "env_index": "0",
            "episode_index": str(episode.index),
            "success": str(episode.success).lower(),
            "return": repr(episode.return_),
            "length": str(HORIZON),
        }
        assert meta["dm1.status"] == {"status": "completed", "num_steps": str(HORIZON)}
        assert meta["dm1.episode"]["control_freq_hz"] == "20.0"


def test_steps_match_the_denormalised_trajectory(recorded):
    recorder, episodes, norm = recorded
    for path, episode in zip(recorder.paths, episodes, strict=False):
        td, topics = episode.trajectory, read_mcap(path)
        assert episode.length == td.shape[0] == HORIZON
        steps = list(range(HORIZON))
        for topic in ("/action", "/reward", "/success", "/tf/robot0_eef", "/tf/cube"):
            assert_stamped_per_step(topics, topic, steps)
        assert not any(topic.startswith("/camera/") for topic in topics)

        action = norm.denormalize_tensor("action", td["action"]).double().numpy()
        np.testing.assert_allclose(values(topics, "/action", "action"), action, rtol=1e-6)
        assert not np.allclose(action, td["action"].numpy())  # denormalisation did something
        np.testing.assert_allclose(values(topics, "/reward", "value"), td["next", "reward"].reshape(-1))
        assert values(topics, "/success", "value") == td["next", "success"].reshape(-1).tolist()

        obs = norm.denormalize_tensor("observation", td["observation"][:, -1]).double().numpy()
        for frame, (pos, quat) in {
            "robot0_eef": (slice(0, 3), slice(3, 7)),
            "cube": (slice(9, 12), slice(12, 16)),
        }.items():
            messages = [m for _, m in topics[f"/tf/{frame}"]]
            translation = [[m.translation.x, m.translation.y, m.translation.z] for m in messages]
            rotation = [[m.rotation.x, m.rotation.y, m.rotation.z, m.rotation.w] for m in messages]
            np.testing.assert_allclose(translation, obs[:, pos], rtol=1e-6, atol=1e-7)
            np.testing.assert_allclose(rotation, obs[:, quat], atol=1e-5)
            assert {m.parent_frame_id for m in messages} == {"world"}


def test_plans_on_replanning_steps(recorded):
    """act_steps defaults to the chunk length: plans at steps 0, 4, 8; each action is its plan's row."""
    recorder, episodes, norm = recorded
    for path, episode in zip(recorder.paths, episodes, strict=False):
        topics = read_mcap(path)
        replans = list(range(0, HORIZON, CHUNK))
        assert_stamped_per_step(topics, "/policy/plan", replans)
        assert values(topics, "/policy/plan", "step") == replans
        assert values(topics, "/policy/plan", "nfe") == [NFE] * len(replans)
        plans = np.array(values(topics, "/policy/plan", "chunk"))
        chunks = norm.denormalize_tensor("action", episode.trajectory["action_orig"][replans])
        np.testing.assert_allclose(plans, chunks.double().numpy(), rtol=1e-6)
        actions = np.array(values(topics, "/action", "action"))
        np.testing.assert_allclose(actions, plans.reshape(-1, ACTION_DIM), rtol=1e-6)


def test_camera_frames(tmp_path):
    recorder = EpisodeRecorder(tmp_path, "lift", obs="image", max_episodes=1, prefix="img")
    episodes = []
    evaluate(
        RandomChunkPolicy(),
        EvalSetup("lift", episodes=1, obs="image", cameras=["agentview"], image_size=32, max_episode_steps=4),
        episode_callback=lambda e: (episodes.append(e), recorder(e)),
    )
    (path,) = recorder.paths
    assert path.name == "img_env0_ep0.mcap"
    topics = read_mcap(path)
    assert_stamped_per_step(topics, "/camera/agentview", range(4))
    decoded = np.stack([np.asarray(Image.open(io.BytesIO(m.data))) for _, m in topics["/camera/agentview"]])
    expected = episodes[0].trajectory["agentview_image"][:, -1].permute(0, 2, 3, 1).numpy()
    np.testing.assert_array_equal(decoded, expected)
    # no normaliser: the observation (image mode: the arm's 9 proprioceptive values) is logged as the env gave it
    assert episodes[0].trajectory["observation"].shape[-1] == 9
    obs = episodes[0].trajectory["observation"][:, -1].double().numpy()
    translations = [[m.translation.x, m.translation.y, m.translation.z] for _, m in topics["/tf/robot0_eef"]]
    np.testing.assert_allclose(translations, obs[:, :3], rtol=1e-6)


@pytest.mark.parametrize("task", sorted(TASKS))
def test_pose_slices_cover_the_observation(task):
    layout = observation_pose_slices(task)
    obs_dim = get_task(task).obs_dim
    assert layout.obs_dim == obs_dim
    for position, quaternion in layout.frames.values():
        assert position.stop - position.start == 3 and quaternion.start == position.stop
        assert quaternion.stop - quaternion.start == 4 and quaternion.stop <= obs_dim
    assert layout.frames["robot0_eef"] == (slice(0, 3), slice(3, 7))


@pytest.mark.parametrize("task", sorted(TASKS))
def test_pose_slices_of_the_image_observation_are_the_arms_only(task):
    layout = observation_pose_slices(task, "image")
    arms = len(get_task(task).robots)
    assert layout.obs_dim == get_task(task).observation_dim("image") == 9 * arms
    assert sorted(layout.frames) == [f"robot{k}_eef" for k in range(arms)]


def test_pose_slices_of_objects():
    assert observation_pose_slices("lift").frames["cube"] == (slice(9, 12), slice(12, 16))
    assert observation_pose_slices("can").frames["Can"] == (slice(16, 19), slice(19, 23))
    transport = observation_pose_slices("transport").frames
    assert list(transport) == ["robot0_eef", "robot1_eef", "payload", "trash", "lid_handle"]
    assert transport["robot1_eef"] == (slice(9, 12), slice(12, 16))
    assert transport["lid_handle"] == (slice(32, 35), slice(35, 39))


def fake_episode(drop: str | None = None, **overrides) -> Episode:
    """A 2-step lift episode with unit quaternions; ``overrides`` replace entries, ``drop`` removes one."""
    unit_quat = torch.zeros(OBS_DIM)
    unit_quat[6] = unit_quat[15] = 1.0
    td = TensorDict(
        {
            "observation": unit_quat.expand(2, 1, OBS_DIM).clone(),
            "action": torch.zeros(2, ACTION_DIM),
            "action_orig": torch.zeros(2, CHUNK, ACTION_DIM),
            "counter": torch.ones(2, 1, dtype=torch.int32),
            "next": {"reward": torch.zeros(2, 1), "success": torch.zeros(2, 1, dtype=torch.bool)},
        },
        [2],
    )
    for key, value in overrides.items():
        td[key] = value
    if drop is not None:
        td = td.exclude(drop)
    return Episode(env_index=0, index=0, success=False, return_=0.0, length=2, trajectory=td)


def test_recorder_validation(tmp_path):
    with pytest.raises(ValueError, match=r"lacks statistics for \['observation'\]"):
        EpisodeRecorder(
            tmp_path, "lift", normalizer=MinMaxNormalizer({"action": (torch.zeros(7), torch.ones(7))})
        )
    with pytest.raises(ValueError, match="max_episodes"):
        EpisodeRecorder(tmp_path, "lift", max_episodes=0)
    with pytest.raises(ValueError, match="image_format"):
        EpisodeRecorder(tmp_path, "lift", image_format="bmp")
    with pytest.raises(KeyError, match="unknown task"):
        EpisodeRecorder(tmp_path, "door")
    recorder = EpisodeRecorder(tmp_path, "lift")
    with pytest.raises(ValueError, match="no trajectory"):
        recorder(Episode(env_index=0, index=0, success=False, return_=0.0, length=2))
    with pytest.raises(KeyError, match="counter"):
        recorder(fake_episode(drop="counter"))
    with pytest.raises(ValueError, match="has 23 features, task 'lift' has 19"):
        recorder(fake_episode(observation=torch.zeros(2, 1, 23)))
    bad_cube = fake_episode().trajectory["observation"].clone()
    bad_cube[..., 12:16] = 1.0
    with pytest.raises(ValueError, match=r"frame 'cube' \(observation\[12:16\]\) has norm 2"):
        recorder(fake_episode(observation=bad_cube))
    assert not list(tmp_path.iterdir())  # rejected before any file was opened
    recorder(fake_episode())
    assert [p.name for p in tmp_path.iterdir()] == ["lift_env0_ep0.mcap"]
    with pytest.raises(FileExistsError):
        EpisodeRecorder(tmp_path, "lift")(fake_episode())
