"""LeRobotDataset v3.0 out and in, without lerobot: the export's layout, a round trip that gives the
same training frames as the HDF5 file, camera videos, training a recipe on a folder, and the faults
(metadata, shapes, non-finite values, short videos, unknown keys, a failed export) named one line each."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch

from dm1.data import DatasetError, RobomimicDataset
from dm1.data.lerobot_export import export_lerobot
from dm1.data.lerobot_export import main as export_main
from dm1.data.lerobot_layout import split_names
from robomimic_fixture import write_robomimic

LENGTHS = (5, 3, 4)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """A Lift file of 3 demos with a 32x32 camera of smooth frames, and its export."""
    root = tmp_path_factory.mktemp("lerobot")
    write_robomimic(root / "lift.hdf5", LENGTHS, image_keys=["agentview_image"], image_hw=(32, 32))
    with h5py.File(root / "lift.hdf5", "r+") as f:  # smooth frames, which a video codec keeps close
        for i, n in enumerate(LENGTHS):  # frame k of the file: a ramp raised by 15 k (each frame its own)
            ramp = np.linspace(0, 60, 32, dtype=np.float32)
            step = 15 * (sum(LENGTHS[:i]) + np.arange(n))
            frames = np.broadcast_to(ramp[None, :, None, None] + step[:, None, None, None], (n, 32, 32, 3))
            f[f"data/demo_{i}/obs/agentview_image"][...] = frames.astype(np.uint8)
    export_lerobot(root / "lift.hdf5", root / "lift_lerobot")
    return root


def test_the_export_has_lerobots_v3_layout(exported):
    root = exported / "lift_lerobot"
    info = json.loads((root / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 20 and info["robot_type"] == "Panda"
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (3, 12, 1)
    features = info["features"]
    assert features["observation.state"]["shape"] == [9] and features["observation.environment_state"][
        "shape"
    ] == [10]
    assert features["observation.images.agentview"]["dtype"] == "video"
    assert split_names(features["observation.state"]["names"]) == [
        ("robot0_eef_pos", 3),
        ("robot0_eef_quat", 4),
        ("robot0_gripper_qpos", 2),
    ]
    data = pq.read_table(root / "data/chunk-000/file-000.parquet")
    assert data.num_rows == 12 and data.column("index").to_pylist() == list(range(12))
    assert data.column("frame_index").to_pylist() == [0, 1, 2, 3, 4, 0, 1, 2, 0, 1, 2, 3]
    assert np.allclose(data.column("timestamp").to_numpy()[:3], [0.0, 0.05, 0.1])
    episodes = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [(e["dataset_from_index"], e["dataset_to_index"], e["length"]) for e in episodes] == [
        (0, 5, 5),
        (5, 8, 3),
        (8, 12, 4),
    ]
    assert episodes[1]["videos/observation.images.agentview/from_timestamp"] == pytest.approx(0.25)
    tasks = pq.read_table(root / "meta/tasks.parquet")
    assert tasks.column("task").to_pylist() == ["lift (robosuite Lift)"]
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["task"]
    stats = json.loads((root / "meta/stats.json").read_text())
    assert (
        stats["action"]["count"] == [12]
        and len(stats["action"]["q99"]) == 7
        and np.array(stats["observation.images.agentview"]["mean"]).shape == (3, 1, 1)
    )
    assert not list(exported.glob(".lift_lerobot.*"))  # no staging folder left


def test_training_frames_from_the_folder_equal_the_hdf5_files(exported):
    args = {"chunk_len": 4, "obs_horizon": 2}
    a = RobomimicDataset(exported / "lift.hdf5", **args)
    b = RobomimicDataset(exported / "lift_lerobot", **args)
    assert a.meta["obs_keys"] == b.meta["obs_keys"] and b.meta["task"] == "lift"
    assert a.fingerprint()["sha256"] == b.fingerprint()["sha256"]
    assert torch.equal(a[torch.arange(len(a))]["action"], b[torch.arange(len(b))]["action"])


def test_camera_frames_come_back_from_the_video_frame_for_frame(exported):
    a = RobomimicDataset(exported / "lift.hdf5", image_keys=["agentview_image"])
    b = RobomimicDataset(exported / "lift_lerobot", image_keys=["agentview_image"])
    x, y = a.frames["agentview_image"].float(), b.frames["agentview_image"].float()
    assert x.shape == y.shape == (12, 3, 32, 32)
    assert (x - y).abs().mean() < 4.0  # AV1 at CRF 30 on smooth frames
    # each frame is its own: the closest exported frame to frame i is frame i
    distances = torch.cdist(x.flatten(1), y.flatten(1))
    assert torch.equal(distances.argmin(0), torch.arange(12))


def test_a_recipe_trains_on_a_lerobot_folder(exported, tmp_path):
    from dm1.recipe import run
    from tiny_recipe import TINY

    write_robomimic(tmp_path / "lift.hdf5", (30, 30, 30))
    export_lerobot(tmp_path / "lift.hdf5", tmp_path / "folder")
    results = run(
        TINY.with_(nfe=(1,), eval_episodes=1), tmp_path / "run", tmp_path / "data", data=tmp_path / "folder"
    )
    assert results[0]["episodes"] == 1
    from dm1.train import load_checkpoint

    assert load_checkpoint(tmp_path / "run" / "checkpoint.pt")["extra"]["data"]["file"] == "folder"


def _broken(exported, tmp_path, change) -> str:
    root = tmp_path / "broken"
    shutil.copytree(exported / "lift_lerobot", root)
    change(root)
    return str(root)


def _edit_info(**changes):
    def change(root):
        info = json.loads((root / "meta/info.json").read_text())
        for key, value in changes.items():
            if value is None:
                info.pop(key)
            else:
                info[key] = value
        (root / "meta/info.json").write_text(json.dumps(info))

    return change


def _rewrite_data(column, values):
    def change(root):
        path = root / "data/chunk-000/file-000.parquet"
        table = pq.read_table(path)
        i = table.column_names.index(column)
        pq.write_table(table.set_column(i, column, values(table)), path)

    return change


def _short_video(root):
    from dm1.data.lerobot_export import _write_video

    path = root / "videos/observation.images.agentview/chunk-000/file-000.mp4"
    _write_video(path, np.zeros((10, 32, 32, 3), np.uint8), 20)


def _nan_state(table):
    values = np.stack(table.column("observation.state").to_numpy(zero_copy_only=False)).astype(np.float32)
    values[7, 2] = np.nan
    return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), 9)


def _narrow_state(table):
    values = np.stack(table.column("observation.state").to_numpy(zero_copy_only=False)).astype(np.float32)
    return pa.FixedSizeListArray.from_arrays(pa.array(values[:, :8].reshape(-1)), 8)


@pytest.mark.parametrize(
    "change, images, match",
    [
        (_edit_info(fps=None), False, r"meta/info.json: 'fps' must be a number > 0, got None"),
        (_edit_info(total_frames=13), False, r"total_frames is 13, but the data files hold 12 frames"),
        (_edit_info(total_episodes=4), False, r"total_episodes is 4, but .* lists 3 episodes"),
        (_edit_info(codebase_version="v2.1"), False, r"codebase_version 'v2.1'; dm1 reads LeRobotDataset v3"),
        (
            _rewrite_data("observation.state", _nan_state),
            False,
            r"column 'observation.state' has a non-finite value at frame 7",
        ),
        (
            _rewrite_data("observation.state", _narrow_state),
            False,
            r"column 'observation.state' holds 8 values per frame, but info.json states shape \[9\]",
        ),
        (_short_video, True, r"file-000.mp4: 10 frames, but episode 2 needs frame 11"),
    ],
)
def test_a_broken_folder_is_refused_naming_the_file_and_key(exported, tmp_path, change, images, match):
    root = _broken(exported, tmp_path, change)
    with pytest.raises(DatasetError, match=match):
        RobomimicDataset(root, image_keys=["agentview_image"] if images else [])


def test_an_unknown_key_lists_the_folders_keys(exported):
    with pytest.raises(
        DatasetError, match=r"no feature for key\(s\) \['nope'\]; low-dim keys: \['robot0_eef_pos'"
    ):
        RobomimicDataset(exported / "lift_lerobot", obs_keys=["nope"])


def test_the_recipe_command_line_stops_on_a_broken_folder_before_training(exported, tmp_path, capsys):
    from dm1.recipe import main
    from tiny_recipe import TINY

    root = _broken(exported, tmp_path, _edit_info(total_frames=99))
    with pytest.raises(SystemExit) as exit_info:
        main(TINY, ["--data", root, "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err.strip()
    assert exit_info.value.code == 2 and err.splitlines()[-1].endswith("the data files hold 12 frames")
    assert "--data:" in err and "total_frames is 99" in err
    assert not (tmp_path / "run" / "checkpoint.pt").exists()


def test_a_failed_export_leaves_no_folder_behind(exported, tmp_path, monkeypatch, capsys):
    import dm1.data.lerobot_export as export

    def fail(*args):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(export, "_write_video", fail)
    with pytest.raises(SystemExit) as exit_info:
        export_main(["--hdf5", str(exported / "lift.hdf5"), "--out", str(tmp_path / "out")])
    assert exit_info.value.code == 2 and "No space left on device" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(DatasetError, match="exists"):
        export_lerobot(exported / "lift.hdf5", exported / "lift_lerobot")


def test_dm1_collect_writes_a_lerobot_folder(tmp_path, capsys):
    from dm1.experts.__main__ import main as collect_main

    out = tmp_path / "lift_lerobot"
    assert (
        collect_main(
            [
                "--task",
                "lift",
                "--episodes",
                "2",
                "--valid-fraction",
                "0.5",
                "--format",
                "lerobot",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    info = json.loads((out / "meta/info.json").read_text())
    assert info["total_episodes"] == 2 and info["total_frames"] > 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lift_lerobot"]  # the scratch HDF5 is gone
    assert RobomimicDataset(out).meta["task"] == "lift"


#: a LeRobotDataset written by LeRobot 0.4.4's own writer (``benchmarks/peers/lerobot/make_fixture.py``, in
#: the peer environment), and the arrays it was given
WRITTEN = Path(__file__).parent / "fixtures" / "lerobot_written"
WRITTEN_EXPECTED = Path(__file__).parent / "fixtures" / "lerobot_written_expected.npz"


def test_a_dataset_written_by_lerobots_own_writer_reads_as_it_was_written():
    """Episodes, low-dim features and actions exactly; the AV1 camera frame for frame (every frame
    close to its source, and closer to it than to its neighbours)."""
    from dm1.data.lerobot_folder import LeRobotFolder

    expected = np.load(WRITTEN_EXPECTED)
    with LeRobotFolder(WRITTEN) as folder:
        assert folder.env_args is None  # foreign: no dm1 metadata
        demos = [folder.read_demo(n, ["observation.state"], ["front_image"]) for n in folder.demo_names]
    assert [len(d.actions) for d in demos] == expected["lengths"].tolist()
    np.testing.assert_array_equal(
        np.concatenate([d.low_dim["observation.state"] for d in demos]), expected["state"]
    )
    np.testing.assert_array_equal(np.concatenate([d.actions for d in demos]), expected["action"])
    frames = np.concatenate([d.images["front_image"] for d in demos]).astype(np.int16)
    source = expected["front"].astype(np.int16)
    error = np.abs(frames - source).mean(axis=(1, 2, 3))
    assert error.max() < 6, error
    shifted = np.abs(frames[1:] - source[:-1]).mean(axis=(1, 2, 3))
    moved = np.abs(source[1:] - source[:-1]).mean(axis=(1, 2, 3)) > 10  # frames whose square moved
    assert (error[1:][moved] < shifted[moved]).all()


def test_dm1_trains_an_image_policy_on_a_dataset_written_by_lerobot():
    """The foreign folder goes through dm1's replay buffer (observation history 2, chunks of 4, the camera
    as ``front_image``) into a MeanFlow objective on an image policy; its loss falls."""
    from dm1.losses import MeanFlowLoss
    from dm1.nn import PolicySpec, VelocityNetConfig, build_velocity_net
    from dm1.train import LogConfig, TrainConfig, train

    dataset = RobomimicDataset(
        WRITTEN, obs_keys=["observation.state"], image_keys=["front_image"], chunk_len=4, obs_horizon=2
    )
    assert len(dataset) == 60
    spec = PolicySpec(
        chunk_len=4,
        action_dim=4,
        obs_dim=6,
        obs_horizon=2,
        obs_keys=("observation.state",),
        cameras=("front",),
        image_size=32,
        net=VelocityNetConfig(image_embed=16, vit_heads=2, cond_dim=16, width=32, depth=1),
    )
    torch.manual_seed(0)
    buffer = dataset.replay_buffer(32, seed=0)
    batch = buffer.sample()
    assert batch["front_image"].shape == (32, 2, 3, 32, 32) and batch["observation"].shape == (32, 2, 6)
    result = train(
        MeanFlowLoss(build_velocity_net(spec)),
        buffer.sample,
        TrainConfig(train_steps=200, lr=3e-3, warmup_steps=10, min_lr_ratio=1.0),
        log=LogConfig(log_every=20),
    )
    losses = [row["loss_meanflow"] for row in result.history]
    assert np.isfinite(losses).all() and np.mean(losses[-3:]) < 0.5 * losses[0], losses


def test_the_recipes_check_of_a_folder_reads_frame_shapes_without_decoding(exported, monkeypatch):
    """``check_demonstrations`` on an image folder takes the frames' shape from the video's stream header:
    nothing is decoded, and a policy of another image size is refused with the feature and both shapes."""
    from dm1.data import DatasetError
    from dm1.data.lerobot_folder import LeRobotFolder
    from dm1.recipe.runner import check_demonstrations

    def no_decoding(self, path):
        raise AssertionError(f"decoded {path}")

    monkeypatch.setattr(LeRobotFolder, "_decoded", no_decoding)
    folder = exported / "lift_lerobot"
    with LeRobotFolder(folder) as opened:
        assert opened.image_shapes(opened.demo_names[0], ["agentview_image"]) == {
            "agentview_image": (32, 32, 3)
        }
    check_demonstrations(folder, "lift", "image", cameras=("agentview",), image_size=32)
    with pytest.raises(
        DatasetError,
        match=r"agentview_image' holds frames \[N, 32, 32, 3\], but the policy takes \[N, 84, 84, 3\]",
    ):
        check_demonstrations(folder, "lift", "image", cameras=("agentview",), image_size=84)
