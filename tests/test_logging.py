"""Tests for dm1.rollout_log: MCAP episode logs (foxglove schemas, the mcap writer), read back with the mcap reader."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
from mcap.reader import make_reader
from PIL import Image

from dm1.envs.robosuite_import import import_robosuite
from dm1.rollout_log import (
    ACTION_TOPIC,
    PLAN_TOPIC,
    REWARD_TOPIC,
    SUCCESS_TOPIC,
    WORLD_FRAME,
    EpisodeLogger,
    PartialMCAPWarning,
    camera_topic,
    partial_path,
    poses_from_mujoco_bodies,
    poses_from_robosuite_obs,
    read_mcap,
    read_mcap_metadata,
    transform_topic,
)

CAMERAS = ("agentview", "robot0_eye_in_hand")
NUM_STEPS = 6
STEP_NS = 50_000_000  # 1 / 20 Hz


def _unit_quaternion(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def _synthetic_steps(rng: np.random.Generator) -> list[dict]:
    steps = []
    for i in range(NUM_STEPS):
        steps.append(
            {
                "images": {c: rng.integers(0, 256, size=(16, 16, 3), dtype=np.uint8) for c in CAMERAS},
                "poses": {
                    "robot0_eef": (rng.normal(size=3), _unit_quaternion(rng)),
                    "cube": (rng.normal(size=3), _unit_quaternion(rng)),
                },
                "plan": rng.normal(size=(4, 7)).astype(np.float32),
                "action": rng.normal(size=7).astype(np.float32),
                "reward": float(rng.random()),
                "success": i == NUM_STEPS - 1,
                "nfe": 1 + i % 2,
            }
        )
    return steps


def _decode_image(data: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


def test_round_trip_every_topic(tmp_path):
    path = tmp_path / "episode.mcap"
    steps = _synthetic_steps(np.random.default_rng(0))
    with EpisodeLogger(path, cameras=CAMERAS, control_freq=20, metadata={"task": "lift"}) as log:
        for i, kwargs in enumerate(steps):
            log.log_step(i, **kwargs)

    assert path.exists() and not (tmp_path / "episode.mcap.tmp").exists()
    topics = read_mcap(path)
    expected_topics = {camera_topic(c) for c in CAMERAS} | {
        transform_topic("robot0_eef"),
        transform_topic("cube"),
    }
    expected_topics |= {PLAN_TOPIC, ACTION_TOPIC, REWARD_TOPIC, SUCCESS_TOPIC}
    assert set(topics) == expected_topics
    for topic, messages in topics.items():
        assert [t for t, _ in messages] == [i * STEP_NS for i in range(NUM_STEPS)], topic

    for i, kwargs in enumerate(steps):
        assert topics[PLAN_TOPIC][i][1] == {
            "step": i,
            "chunk": kwargs["plan"].astype(np.float64).tolist(),
            "nfe": kwargs["nfe"],
        }
        assert topics[ACTION_TOPIC][i][1] == {
            "step": i,
            "action": kwargs["action"].astype(np.float64).tolist(),
        }
        assert topics[REWARD_TOPIC][i][1] == {"step": i, "value": kwargs["reward"]}
        assert topics[SUCCESS_TOPIC][i][1] == {"step": i, "value": kwargs["success"]}
        for camera in CAMERAS:
            image = topics[camera_topic(camera)][i][1]
            assert image.format == "png" and image.frame_id == camera
            assert (image.timestamp.seconds, image.timestamp.nanos) == divmod(i * STEP_NS, 1_000_000_000)
            np.testing.assert_array_equal(_decode_image(image.data), kwargs["images"][camera])
        for frame, (position, quaternion) in kwargs["poses"].items():
            transform = topics[transform_topic(frame)][i][1]
            assert (transform.parent_frame_id, transform.child_frame_id) == (WORLD_FRAME, frame)
            assert transform.timestamp.ToNanoseconds() == i * STEP_NS
            t, r = transform.translation, transform.rotation
            np.testing.assert_allclose([t.x, t.y, t.z], position, rtol=0, atol=1e-12)
            np.testing.assert_allclose([r.x, r.y, r.z, r.w], quaternion, rtol=0, atol=1e-12)

    metadata = read_mcap_metadata(path)
    assert metadata["dm1.status"] == {"status": "completed", "num_steps": str(NUM_STEPS)}
    assert metadata["dm1.user"] == {"task": "lift"}
    assert metadata["dm1.episode"]["cameras"] == ",".join(CAMERAS)


def test_official_schemas_and_publish_time(tmp_path):
    path = tmp_path / "episode.mcap"
    steps = _synthetic_steps(np.random.default_rng(1))[:2]
    with EpisodeLogger(path, cameras=CAMERAS) as log:
        for i, kwargs in enumerate(steps):
            log.log_step(i, **kwargs)
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        schemas = {channel.topic: schema for schema, channel, _ in reader.iter_messages()}
        stream.seek(0)
        assert all(m.publish_time == m.log_time for _, _, m in make_reader(stream).iter_messages())
    assert schemas[camera_topic("agentview")].name == "foxglove.CompressedImage"
    assert schemas[transform_topic("cube")].name == "foxglove.FrameTransform"
    assert {schemas[t].encoding for t in (PLAN_TOPIC, ACTION_TOPIC, REWARD_TOPIC, SUCCESS_TOPIC)} == {
        "jsonschema"
    }
    assert schemas[PLAN_TOPIC].name == "dm1.PolicyPlan"


_JSON_TYPES = {
    "integer": (int,),
    "number": (int, float),
    "boolean": (bool,),
    "array": (list,),
    "string": (str,),
}


def test_every_json_message_matches_the_schema_stored_beside_it(tmp_path):
    """What a Foxglove user gets for the dm1 topics: the JSON Schema in the file itself (read with the
    standard mcap reader) names every field of every message, with its type."""
    path = tmp_path / "episode.mcap"
    with EpisodeLogger(path, cameras=CAMERAS) as log:
        for i, kwargs in enumerate(_synthetic_steps(np.random.default_rng(4))[:3]):
            log.log_step(i, **kwargs)
    seen = set()
    with open(path, "rb") as stream:
        for schema, channel, message in make_reader(stream).iter_messages():
            if schema.encoding != "jsonschema":
                continue
            spec, data = json.loads(schema.data), json.loads(message.data)
            assert set(data) == set(spec["properties"]) and set(spec.get("required", [])) <= set(data)
            for field, value in data.items():
                types = spec["properties"][field]["type"]
                types = types if isinstance(types, list) else [types]
                allowed = tuple(
                    t for name in types if name != "null" for t in np.atleast_1d(_JSON_TYPES[name])
                )
                assert (value is None and "null" in types) or isinstance(value, allowed), (
                    channel.topic,
                    field,
                )
            seen.add(channel.topic)
    assert seen == {PLAN_TOPIC, ACTION_TOPIC, REWARD_TOPIC, SUCCESS_TOPIC}


def test_jpeg_and_custom_clock(tmp_path):
    path = tmp_path / "episode.mcap"
    rows, cols = np.meshgrid(np.linspace(0, 255, 32), np.linspace(0, 255, 32), indexing="ij")
    image = np.stack([rows, cols, np.full_like(rows, 128.0)], axis=-1).astype(np.uint8)  # smooth ramps
    with EpisodeLogger(
        path, cameras=("front",), control_freq=10, image_format="jpeg", start_time_ns=7
    ) as log:
        for i in (0, 1, 5):
            log.log_step(i, images={"front": image})
    messages = read_mcap(path)[camera_topic("front")]
    assert [t for t, _ in messages] == [7, 7 + 100_000_000, 7 + 500_000_000]
    decoded = _decode_image(messages[0][1].data).astype(np.int16)
    assert messages[0][1].format == "jpeg"
    assert decoded.shape == image.shape and np.abs(decoded - image).mean() < 4


def test_exception_keeps_a_valid_aborted_file(tmp_path):
    path = tmp_path / "episode.mcap"
    steps = _synthetic_steps(np.random.default_rng(2))
    with pytest.raises(RuntimeError, match="simulator exploded"):
        with EpisodeLogger(path, cameras=CAMERAS) as log:
            for i, kwargs in enumerate(steps[:3]):
                log.log_step(i, **kwargs)
            raise RuntimeError("simulator exploded")
    assert path.exists() and not (tmp_path / "episode.mcap.tmp").exists()
    with open(path, "rb") as stream:
        assert make_reader(stream).get_summary() is not None  # finished: summary section and footer
    assert [m["step"] for _, m in read_mcap(path)[ACTION_TOPIC]] == [0, 1, 2]
    status = read_mcap_metadata(path)["dm1.status"]
    assert status == {"status": "aborted", "num_steps": "3", "error": "RuntimeError: simulator exploded"}


def test_bad_step_is_rejected_and_writes_nothing(tmp_path):
    path = tmp_path / "episode.mcap"
    good = np.zeros((16, 16, 3), np.uint8)
    with EpisodeLogger(path, cameras=CAMERAS) as log:
        log.log_step(0, images={"agentview": good}, action=[0.0])
        with pytest.raises(TypeError, match=r"'agentview'.*uint8.*float32"):
            log.log_step(1, images={"agentview": good.astype(np.float32)}, action=[1.0])
        with pytest.raises(ValueError, match=r"'robot0_eye_in_hand'.*\(H, W, 3\).*\(16, 16\)"):
            log.log_step(1, images={"robot0_eye_in_hand": good[..., 0]}, action=[1.0])
        with pytest.raises(ValueError, match=r"unknown camera 'frontview'.*agentview"):
            log.log_step(1, images={"frontview": good}, action=[1.0])
        log.log_step(1, action=[1.0])
    topics = read_mcap(path)
    assert [m["step"] for _, m in topics[ACTION_TOPIC]] == [0, 1]
    assert len(topics[camera_topic("agentview")]) == 1


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        (
            {"poses": {"cube": ([0, 0, 0], [0, 0, 0, 2])}},
            ValueError,
            r"quaternion of frame 'cube'.*unit norm",
        ),
        ({"poses": {"cube": ([0, 0], [0, 0, 0, 1])}}, ValueError, r"frame 'cube'.*shapes"),
        ({"poses": {"world": ([0, 0, 0], [0, 0, 0, 1])}}, ValueError, "'world' is the parent frame"),
        ({"poses": {"bad frame": ([0, 0, 0], [0, 0, 0, 1])}}, ValueError, "frame name"),
        ({"plan": np.zeros(3)}, ValueError, "plan must have 2 dimension"),
        ({"action": [0.0, np.nan]}, ValueError, "action contains non-finite"),
        ({"reward": float("inf")}, ValueError, "reward contains non-finite"),
        ({"reward": "high"}, TypeError, "reward must be numeric"),
        ({"success": 1}, TypeError, "success must be a bool"),
        ({"nfe": 2}, ValueError, "nfe was given without plan"),
        ({"plan": np.zeros((2, 2)), "nfe": -1}, ValueError, "nfe must be a non-negative int"),
    ],
)
def test_bad_values_are_named(tmp_path, kwargs, error, match):
    with EpisodeLogger(tmp_path / "episode.mcap", cameras=CAMERAS) as log:
        with pytest.raises(error, match=match):
            log.log_step(0, **kwargs)


def test_steps_must_increase_and_logger_must_be_open(tmp_path):
    logger = EpisodeLogger(tmp_path / "episode.mcap", cameras=CAMERAS)
    with pytest.raises(RuntimeError, match="inside `with"):
        logger.log_step(0, reward=0.0)
    with logger as log:
        log.log_step(3, reward=0.0)
        with pytest.raises(ValueError, match="got 3 after 3"):
            log.log_step(3, reward=0.0)
    with pytest.raises(RuntimeError, match="inside `with"):
        logger.log_step(4, reward=0.0)


def test_existing_file_and_bad_constructor_arguments(tmp_path):
    path = tmp_path / "episode.mcap"
    path.write_bytes(b"old")
    (tmp_path / "episode.partial.mcap").write_bytes(b"stale, from a killed run")
    with pytest.raises(FileExistsError, match="overwrite=True"):
        with EpisodeLogger(path):
            pass
    with EpisodeLogger(path, overwrite=True) as log:
        log.log_step(0, reward=1.0)
    assert read_mcap(path)[REWARD_TOPIC] == [(0, {"step": 0, "value": 1.0})]
    assert not (tmp_path / "episode.partial.mcap").exists()
    with pytest.raises(ValueError, match="camera name"):
        EpisodeLogger(path, cameras=("agent view",))
    with pytest.raises(TypeError, match="sequence of names"):
        EpisodeLogger(path, cameras="agentview")
    with pytest.raises(ValueError, match="control_freq"):
        EpisodeLogger(path, control_freq=0)
    with pytest.raises(ValueError, match="image_format"):
        EpisodeLogger(path, image_format="bmp")
    with pytest.raises(TypeError, match="metadata must map str to str"):
        EpisodeLogger(path, metadata={"seed": 3})


def test_robosuite_lift_poses(tmp_path):
    suite = import_robosuite()
    env = suite.make(
        "Lift",
        robots="Panda",
        has_renderer=False,
        has_offscreen_renderer=False,
        use_camera_obs=False,
        control_freq=20,
    )
    try:
        obs = env.reset()
        path = tmp_path / "lift.mcap"
        logged = []
        with EpisodeLogger(path, cameras=()) as log:
            for i in range(5):
                poses = poses_from_robosuite_obs(obs)
                action = np.zeros(env.action_dim)
                log.log_step(i, poses=poses, action=action, reward=0.0, success=bool(env._check_success()))
                logged.append(poses)
                obs, _, _, _ = env.step(action)
        sim_pose = poses_from_mujoco_bodies(env.sim, [env.cube.root_body])[env.cube.root_body]
        with pytest.raises(ValueError, match="no body named 'nope'"):
            poses_from_mujoco_bodies(env.sim, ["nope"])
    finally:
        env.close()

    assert set(logged[0]) == {"robot0_eef", "cube"}
    np.testing.assert_allclose(sim_pose[0], obs["cube_pos"], atol=1e-9)
    np.testing.assert_allclose(np.abs(sim_pose[1] @ obs["cube_quat"]), 1.0, atol=1e-6)
    topics = read_mcap(path)
    for frame in ("robot0_eef", "cube"):
        transforms = [m for _, m in topics[transform_topic(frame)]]
        assert len(transforms) == 5
        for transform, poses in zip(transforms, logged, strict=True):
            t = transform.translation
            np.testing.assert_allclose([t.x, t.y, t.z], poses[frame][0], atol=1e-12)


def test_obs_without_end_effector_is_rejected():
    with pytest.raises(ValueError, match="no end-effector pose"):
        poses_from_robosuite_obs({"cube_pos": np.zeros(3), "cube_quat": np.array([0, 0, 0, 1.0])})


KILLED_WRITER = """
import os, signal, sys
import numpy as np
from dm1.rollout_log import EpisodeLogger
log = EpisodeLogger(sys.argv[1]).__enter__()
for i in range(int(sys.argv[2])):
    log.log_step(i, plan=np.zeros((16, 7), np.float32), action=np.full(7, i, np.float32), reward=0.0,
                 success=False, nfe=1)
os.kill(os.getpid(), signal.SIGKILL)  # no __exit__, no summary: the partial file stays
"""


def test_a_killed_writers_log_is_read_by_the_mcap_package_to_its_last_complete_chunk(tmp_path):
    import subprocess
    import sys

    from mcap.exceptions import EndOfFile
    from mcap.reader import NonSeekingReader

    path = tmp_path / "episode.mcap"
    killed = subprocess.run([sys.executable, "-c", KILLED_WRITER, str(path), "3000"], timeout=120)
    assert killed.returncode == -9
    leftover = tmp_path / "episode.partial.mcap"
    assert leftover.exists() and not path.exists() and partial_path(path) == leftover
    actions = []
    with leftover.open("rb") as stream:  # the reader Foxglove's tooling is built on, no dm1 code
        with pytest.raises(EndOfFile):
            for _, channel, message in NonSeekingReader(stream).iter_messages(log_time_order=False):
                if channel.topic == ACTION_TOPIC:
                    actions.append(json.loads(message.data)["action"][0])
    assert len(actions) > 2000  # all but the open chunk (64 KiB) of the ~3000 steps
    assert actions == list(range(len(actions)))
    with pytest.warns(PartialMCAPWarning, match=r"episode\.partial\.mcap: MCAP file cut short"):
        topics = read_mcap(leftover)
    assert [msg["action"][0] for _, msg in topics[ACTION_TOPIC]] == actions


def test_a_killed_writers_log_is_recovered_as_a_complete_file_that_the_default_reader_opens(tmp_path, capsys):
    import subprocess
    import sys
    import warnings

    from mcap.reader import make_reader

    from dm1.rollout_log import read_mcap_metadata, recover_mcap
    from dm1.rollout_log.__main__ import main as rollout_log_main

    path = tmp_path / "episode.mcap"
    subprocess.run([sys.executable, "-c", KILLED_WRITER, str(path), "3000"], timeout=120)
    leftover = partial_path(path)
    kept = leftover.read_bytes()
    with pytest.warns(PartialMCAPWarning):
        readable = [msg["action"][0] for _, msg in read_mcap(leftover)[ACTION_TOPIC]]
    log = recover_mcap(leftover)
    assert log.path == path and log.steps == len(readable) > 2000 and leftover.read_bytes() == kept
    with path.open("rb") as stream:  # the mcap package's reader at its defaults: summary, index, footer
        reader = make_reader(stream)
        assert reader.get_summary().statistics.message_count == log.messages
        actions = [
            json.loads(m.data)["action"][0]
            for _, c, m in reader.iter_messages(log_time_order=True)
            if c.topic == ACTION_TOPIC
        ]
    assert actions == readable
    with warnings.catch_warnings():
        warnings.simplefilter("error", PartialMCAPWarning)  # complete now: no warning
        read_mcap(path)
    metadata = read_mcap_metadata(path)
    assert metadata["dm1.status"]["status"] == "recovered" and metadata["dm1.status"]["num_steps"] == str(
        log.steps
    )
    assert metadata["dm1.episode"] == _episode_metadata_of_partial(leftover)
    with pytest.raises(FileExistsError, match=r"episode\.mcap: exists"):
        recover_mcap(leftover)
    assert rollout_log_main(["recover", str(leftover), "--out", str(tmp_path / "again.mcap")]) == 0
    assert (
        capsys.readouterr().out.strip()
        == f"wrote {tmp_path / 'again.mcap'}: {log.messages} messages, {log.steps} control steps"
    )
    (tmp_path / "not.partial.mcap").write_bytes(b"not an mcap file at all")
    with pytest.raises(SystemExit) as stop:
        rollout_log_main(["recover", str(tmp_path / "not.partial.mcap")])
    assert stop.value.code == 2 and "not an MCAP file" in capsys.readouterr().err
    assert not (tmp_path / "not.mcap").exists()


def _episode_metadata_of_partial(path):
    """The ``dm1.episode`` record of a file without summary, read front to back."""
    from mcap.reader import NonSeekingReader

    with path.open("rb") as stream:
        for record in NonSeekingReader(stream).iter_metadata():
            if record.name == "dm1.episode":
                return dict(record.metadata)
    return None
