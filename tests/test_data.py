"""dm1.data: robomimic HDF5 -> replay buffer of (observation history, action chunk, mask) batches."""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dm1.data import DatasetError, RobomimicDataset, chunk_indices, task_for_env
from dm1.data.normalize import MinMaxNormalizer
from fuzz_scale import fuzz_scale
from robomimic_fixture import LIFT_OBS_DIMS, write_robomimic

LIFT_KEYS = ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"]
MASKS = {"train": ["demo_0", "demo_2"], "valid": ["demo_1"]}


@pytest.fixture
def lift_file(tmp_path: Path) -> tuple[Path, dict]:
    path = tmp_path / "lift.hdf5"
    return path, write_robomimic(path, lengths=(5, 3, 4), masks=MASKS)


def raw_observation(written: dict, demo: str, keys=LIFT_KEYS) -> torch.Tensor:
    return torch.from_numpy(np.concatenate([written[demo][k] for k in keys], axis=1)).float()


def raw_action(written: dict, demo: str) -> torch.Tensor:
    return torch.from_numpy(written[demo]["actions"]).float()


# --- indices -------------------------------------------------------------------------------------------


def test_chunk_indices_exact():
    chunks = chunk_indices(torch.tensor([3, 2]), chunk_len=3, obs_horizon=2)
    assert chunks.batch_size == torch.Size([5])
    assert chunks["obs_index"].tolist() == [[0, 0], [0, 1], [1, 2], [3, 3], [3, 4]]
    assert chunks["action_index"].tolist() == [[0, 1, 2], [1, 2, 2], [2, 2, 2], [3, 4, 4], [4, 4, 4]]
    assert chunks["action_mask"].tolist() == [
        [True, True, True],
        [True, True, False],
        [True, False, False],
        [True, True, False],
        [True, False, False],
    ]
    assert chunks["episode"].tolist() == [0, 0, 0, 1, 1]


# --- batches -------------------------------------------------------------------------------------------


def test_batch_keys_shapes_dtypes(lift_file):
    path, _ = lift_file
    ds = RobomimicDataset(path, chunk_len=4, obs_horizon=2)
    assert len(ds) == 12
    batch = ds.replay_buffer(batch_size=6, seed=0).sample()
    assert batch.batch_size == torch.Size([6])
    assert batch["observation"].shape == (6, 2, 19) and batch["observation"].dtype == torch.float32
    assert batch["action"].shape == (6, 4, 7) and batch["action"].dtype == torch.float32
    assert batch["action_mask"].shape == (6, 4) and batch["action_mask"].dtype == torch.bool
    assert batch["episode"].shape == (6,) and batch["episode"].dtype == torch.int64
    assert batch["action_mask"][:, 0].all()


def test_default_keys_and_task_from_env_name(lift_file):
    path, _ = lift_file
    ds = RobomimicDataset(path)
    assert ds.meta["task"] == "lift" and ds.meta["env_name"] == "Lift"
    assert ds.meta["obs_keys"] == LIFT_KEYS  # task order; robot0_joint_pos is not a Lift key
    assert ds.meta["obs_key_dims"] == {key: LIFT_OBS_DIMS[key] for key in LIFT_KEYS}
    assert ds.meta["obs_dim"] == 19 and ds.meta["action_dim"] == 7
    assert ds.env_args["env_name"] == "Lift"


def test_object_state_alias_and_custom_order(lift_file):
    path, written = lift_file
    ds = RobomimicDataset(path, obs_keys=["object-state", "robot0_joint_pos"])
    assert ds.meta["obs_keys"] == ["object", "robot0_joint_pos"]
    raw = raw_observation(written, "demo_0", ["object", "robot0_joint_pos"])
    torch.testing.assert_close(
        ds.normalizer.denormalize_tensor("observation", ds[0:5]["observation"][:, 0]), raw
    )


def test_a_foreign_or_missing_env_needs_the_observation_keys_named(tmp_path):
    path = tmp_path / "other.hdf5"
    write_robomimic(path, env_name="Door", obs_dims={"b": 2, "a": 1})
    with pytest.raises(
        DatasetError, match=r"other\.hdf5: the file is of env 'Door'.*obs_keys=\[\.\.\.\].*\['a', 'b'\]"
    ):
        RobomimicDataset(path)
    ds = RobomimicDataset(path, obs_keys=["b", "a"])
    assert ds.meta["task"] is None and ds.meta["obs_keys"] == ["b", "a"] and ds.meta["obs_dim"] == 3
    with h5py.File(path, "r+") as file:
        del file["data"].attrs["env_args"]
    with pytest.raises(DatasetError, match=r"other\.hdf5: the file has no 'env_args'"):
        RobomimicDataset(path)
    assert task_for_env("TwoArmTransport") == "transport" and task_for_env("Door") is None


def test_a_mask_naming_a_demo_twice_is_refused(tmp_path):
    path = tmp_path / "twice.hdf5"
    write_robomimic(path, masks={"train": ["demo_0", "demo_1", "demo_0"]})
    with pytest.raises(
        DatasetError, match=r"twice\.hdf5.*'mask/train' names demos more than once: \['demo_0'\]"
    ):
        RobomimicDataset(path, split="train")


@pytest.mark.parametrize(
    ("masks", "message"),
    [
        ({"train": ["demo_0"], "valid": []}, r"'mask/valid' is empty"),
        (
            {"train": ["demo_0", "demo_1"], "valid": ["demo_1", "demo_2"]},
            r"'mask/train' and 'mask/valid' share demos: \['demo_1'\]",
        ),
        (
            {"train": ["demo_0"], "20_percent_train": ["demo_1"], "20_percent_valid": ["demo_1"]},
            r"'mask/20_percent_train' and 'mask/20_percent_valid' share demos",
        ),
    ],
)
def test_masks_are_checked_even_when_the_split_is_not_used(tmp_path, masks, message):
    path = tmp_path / "masks.hdf5"
    write_robomimic(path, masks=masks)
    with pytest.raises(DatasetError, match=rf"masks\.hdf5: {message}"):
        RobomimicDataset(path)  # split=None: every demo, masks unused


def test_actions_outside_the_action_space_are_refused_or_clipped_on_request(tmp_path):
    path = tmp_path / "loud.hdf5"
    write_robomimic(path, lengths=(5, 6, 4))
    with h5py.File(path, "r+") as file:
        file["data/demo_1/actions"][3, 2] = 2.0
    with pytest.raises(
        DatasetError,
        match=r"loud\.hdf5: 'data/demo_1/actions'\[3, 2\] = 2 lies outside the action space \[-1, 1\]",
    ):
        RobomimicDataset(path)
    with pytest.warns(UserWarning, match=r"clipped 1 action entries to the action space \[-1, 1\]"):
        clipped = RobomimicDataset(path, clip_actions=True)
    raw = clipped.normalizer.denormalize_tensor("action", clipped.frames["action"])
    assert raw.max() <= 1.0 + 1e-6 and torch.isclose(raw[5 + 3, 2], torch.tensor(1.0), atol=1e-5)
    write_robomimic(path, lengths=(5, 6, 4), env_name="Door", obs_dims={"a": 2})  # action space unknown
    with h5py.File(path, "r+") as file:
        file["data/demo_0/actions"][0, 0] = 5.0
    assert RobomimicDataset(path, obs_keys=["a"]).meta["task"] is None


def test_quaternion_keys_must_hold_unit_quaternions(tmp_path):
    path = tmp_path / "quat.hdf5"
    write_robomimic(path, lengths=(5, 6))
    with h5py.File(path, "r+") as file:
        file["data/demo_1/obs/robot0_eef_quat"][4] *= 1.5
    with pytest.raises(
        DatasetError, match=r"quat\.hdf5: 'data/demo_1/obs/robot0_eef_quat'\[4\] has norm 1\.5, not a unit"
    ):
        RobomimicDataset(path)
    write_robomimic(path, lengths=(5, 6))
    with h5py.File(path, "r+") as file:  # position and quaternion datasets swapped
        for group in ("data/demo_0/obs", "data/demo_1/obs"):
            file[group].move("robot0_eef_pos", "tmp")
            file[group].move("robot0_eef_quat", "robot0_eef_pos")
            file[group].move("tmp", "robot0_eef_quat")
    with pytest.raises(DatasetError, match=r"robot0_eef_quat' must hold quaternions \[N, 4\], got width 3"):
        RobomimicDataset(path)


def test_an_outlier_is_refused_unless_normalization_is_robust(tmp_path):
    path = tmp_path / "outlier.hdf5"
    write_robomimic(path, lengths=(50, 40, 60))
    with h5py.File(path, "r+") as file:
        file["data/demo_1/obs/object"][7, 2] = 1e6
    with pytest.raises(DatasetError, match=r"outlier\.hdf5: 'data/demo_1' object\[7, 2\] = 1e\+06 lies"):
        RobomimicDataset(path)
    robust = RobomimicDataset(path, normalization="quantile")
    spread = robust.frames["observation"][:, :3].abs()  # eef_pos: untouched by the outlier
    assert spread.max() < 2.0 and spread.std() > 0.2  # not squashed to a point by the 1e6


def test_end_of_episode_chunks_are_padded_and_masked(lift_file):
    path, written = lift_file
    ds = RobomimicDataset(path, chunk_len=4)
    # demo_1 (3 steps) occupies steps 5..7; its last step starts a chunk of one real action
    last = ds[7]
    expected = ds.normalizer.normalize_tensor("action", raw_action(written, "demo_1")[[2, 2, 2, 2]])
    torch.testing.assert_close(last["action"], expected)
    assert last["action_mask"].tolist() == [True, False, False, False]
    middle = ds[6]
    assert middle["action_mask"].tolist() == [True, True, False, False]
    expected = ds.normalizer.normalize_tensor("action", raw_action(written, "demo_1")[[1, 2, 2, 2]])
    torch.testing.assert_close(middle["action"], expected)
    assert ds[0]["action_mask"].all() and ds[7]["episode"].item() == 1


def test_observation_history_repeats_first_frame(lift_file):
    path, written = lift_file
    ds = RobomimicDataset(path, obs_horizon=3)
    obs = ds.normalizer.normalize_tensor("observation", raw_observation(written, "demo_1"))
    torch.testing.assert_close(ds[5]["observation"], obs[[0, 0, 0]])
    torch.testing.assert_close(ds[6]["observation"], obs[[0, 0, 1]])
    torch.testing.assert_close(ds[7]["observation"], obs[[0, 1, 2]])


def test_every_step_starts_a_chunk_without_replacement(lift_file):
    path, _ = lift_file
    rb = RobomimicDataset(path).replay_buffer(batch_size=4, seed=3, replacement=False)
    seen = torch.cat([rb.sample()["index"] for _ in range(3)])
    assert sorted(seen.tolist()) == list(range(12))


def test_reproducible_sampling(lift_file):
    path, _ = lift_file
    ds = RobomimicDataset(path)

    def draws(seed):
        rb = ds.replay_buffer(batch_size=5, seed=seed)
        return torch.stack([rb.sample()["index"] for _ in range(4)])

    assert torch.equal(draws(7), draws(7))
    assert not torch.equal(draws(7), draws(8))
    first, second = ds.replay_buffer(5, seed=7).sample(), ds.replay_buffer(5, seed=7).sample()
    assert (first == second).all()


# --- normalisation and splits ------------------------------------------------------------------------


def test_normalised_range_and_round_trip(lift_file):
    path, written = lift_file
    ds = RobomimicDataset(path, split="train")
    for key in ("observation", "action"):
        values = ds.frames[key]
        torch.testing.assert_close(values.amin(0), torch.full_like(values[0], -1.0))
        torch.testing.assert_close(values.amax(0), torch.full_like(values[0], 1.0))
    batch = ds[0:5]
    torch.testing.assert_close(
        ds.normalizer.denormalize_tensor("action", batch["action"][:, 0]), raw_action(written, "demo_0")
    )


def test_split_from_masks_uses_train_statistics(lift_file):
    path, _ = lift_file
    train = RobomimicDataset(path, split="train")
    valid = RobomimicDataset(path, split="valid")
    assert train.demo_names == ["demo_0", "demo_2"] and valid.demo_names == ["demo_1"] and len(valid) == 3
    for a, b in zip(train.normalizer.state()["low"], valid.normalizer.state()["low"], strict=True):
        torch.testing.assert_close(a, b)
    everything = RobomimicDataset(path, split=None)
    assert everything.demo_names == ["demo_0", "demo_1", "demo_2"]
    assert everything.frames["action"].abs().max() <= 1.0  # statistics over the loaded demos
    with pytest.raises(DatasetError, match=r"no split 'test'.*available: \['train', 'valid'\]"):
        RobomimicDataset(path, split="test")


def test_passed_normalizer_is_used_and_checked(lift_file):
    path, _ = lift_file
    train = RobomimicDataset(path, split="train")
    valid = RobomimicDataset(path, split="valid", normalizer=train.normalizer)
    assert valid.normalizer is train.normalizer
    wrong = MinMaxNormalizer(
        {"observation": (torch.zeros(3), torch.ones(3)), "action": (torch.zeros(7), torch.ones(7))}
    )
    with pytest.raises(ValueError, match="'observation' must have shape \\(19,\\)"):
        RobomimicDataset(path, normalizer=wrong)


def test_meta_and_normalizer_survive_a_checkpoint(lift_file, tmp_path):
    path, _ = lift_file
    ds = RobomimicDataset(path, chunk_len=2)
    torch.save({"meta": ds.meta, "normalizer": ds.normalizer.state()}, tmp_path / "ckpt.pt")
    loaded = torch.load(tmp_path / "ckpt.pt", weights_only=True)
    assert loaded["meta"] == ds.meta
    restored = MinMaxNormalizer.from_state(loaded["normalizer"])
    torch.testing.assert_close(
        restored.normalize_tensor("action", ds.frames["action"]),
        ds.normalizer.normalize_tensor("action", ds.frames["action"]),
    )


# --- images ---------------------------------------------------------------------------------------------


def test_image_keys_channel_first_uint8(tmp_path):
    path = tmp_path / "image.hdf5"
    written = write_robomimic(
        path, lengths=(4, 2), image_keys=["agentview_image", "robot0_eye_in_hand_image"]
    )
    ds = RobomimicDataset(path, image_keys=["agentview_image"], obs_horizon=2)
    assert ds.meta["image_keys"] == ["agentview_image"] and ds.meta["image_shapes"] == {
        "agentview_image": [3, 8, 6]
    }
    batch = ds.replay_buffer(batch_size=3, seed=0).sample()
    assert batch["agentview_image"].shape == (3, 2, 3, 8, 6) and batch["agentview_image"].dtype == torch.uint8
    assert "robot0_eye_in_hand_image" not in batch.keys()
    first = torch.from_numpy(written["demo_1"]["agentview_image"]).permute(0, 3, 1, 2)
    assert torch.equal(ds[4]["agentview_image"], first[[0, 0]])
    assert torch.equal(ds[5]["agentview_image"], first[[0, 1]])


# --- errors ---------------------------------------------------------------------------------------------


def _edit(path: Path, edit) -> None:
    with h5py.File(path, "r+") as f:
        edit(f)


def _replace(f: h5py.File, name: str, data) -> None:
    del f[name]
    f.create_dataset(name, data=data)


BAD_FILES = {
    "missing data group": (lambda f: f.move("data", "other"), "'data'"),
    "no demos": (lambda f: [f["data"].pop(k) for k in list(f["data"])], "no demos"),
    "missing actions": (lambda f: f["data/demo_2"].pop("actions"), "data/demo_2/actions"),
    "int actions": (
        lambda f: _replace(f, "data/demo_2/actions", np.ones((4, 7), int)),
        "data/demo_2/actions",
    ),
    "string actions": (
        lambda f: _replace(f, "data/demo_2/actions", np.full((4, 7), "a", "S1")),
        "data/demo_2/actions",
    ),
    "1-D actions": (lambda f: _replace(f, "data/demo_2/actions", np.ones(4)), "data/demo_2/actions"),
    "obs length": (
        lambda f: _replace(f, "data/demo_2/obs/object", np.ones((5, 10))),
        "data/demo_2/obs/object",
    ),
    "action dim": (lambda f: _replace(f, "data/demo_2/actions", np.ones((4, 6))), "data/demo_2"),
    "NaN action": (
        lambda f: _replace(f, "data/demo_0/actions", np.full((5, 7), np.nan)),
        "data/demo_0/actions",
    ),
    "num_samples": (lambda f: f["data/demo_2"].attrs.modify("num_samples", 9), "data/demo_2"),
    "env_args json": (lambda f: f["data"].attrs.modify("env_args", "{not json"), "env_args"),
    "unknown mask demo": (lambda f: _replace(f, "mask/train", np.array([b"demo_9"])), "mask/train"),
    "missing obs key": (lambda f: f["data/demo_2/obs"].pop("object"), "available"),
}


@pytest.mark.parametrize("case", list(BAD_FILES))
def test_malformed_file_raises_dataset_error(lift_file, case):
    path, _ = lift_file
    edit, fragment = BAD_FILES[case]
    _edit(path, edit)
    with pytest.raises(DatasetError) as info:
        RobomimicDataset(path, split="train")
    assert str(path) in str(info.value) and fragment in str(info.value)


def test_missing_obs_key_lists_available(lift_file):
    path, _ = lift_file
    with pytest.raises(DatasetError, match=r"\['robot0_joint_vel'\] absent.*available: \['object', "):
        RobomimicDataset(path, obs_keys=["robot0_joint_vel"])


@pytest.mark.parametrize(
    ("case", "content"),
    [("empty", b""), ("not hdf5", b"hello, not an HDF5 file\n" * 10), ("truncated", None), ("missing", None)],
)
def test_unreadable_file_raises_dataset_error(lift_file, case, content):
    path, _ = lift_file
    if case == "truncated":
        content = path.read_bytes()[: path.stat().st_size // 2]
    if case == "missing":
        path.unlink()
    else:
        path.write_bytes(content)
    with pytest.raises(DatasetError, match=str(path)):
        RobomimicDataset(path)


def _hang(path, group, name, conn):  # what libhdf5 does on some damaged global heaps: spin, never return
    time.sleep(600)


def _die(path, group, name, conn):
    os._exit(1)


@pytest.mark.parametrize(("child", "message"), [(_hang, r"did not finish in 1 s"), (_die, r"died")])
def test_a_read_that_hangs_or_dies_ends_in_a_dataset_error(lift_file, monkeypatch, child, message):
    """The env_args attribute is read in a child process with a deadline: a file on which libhdf5 spins
    (measured on a Square demonstration file whose last 4096 bytes were zeroed) fails instead of hanging."""
    import dm1.data.bounded_read as bounded_read

    path, _ = lift_file
    monkeypatch.setattr(bounded_read, "_read_in_child", child)
    monkeypatch.setattr(bounded_read, "ATTRIBUTE_DEADLINE_S", 1.0)
    tic = time.monotonic()
    with pytest.raises(DatasetError, match=rf"{path}: .*env_args.*{message}"):
        RobomimicDataset(path)
    assert time.monotonic() - tic < 30


def test_a_damaged_env_args_heap_is_a_dataset_error(lift_file):
    path, _ = lift_file
    with h5py.File(path, "r+") as file:  # rewritten last, so its heap is at the end of the file
        file["data"].attrs["env_args"] = json.dumps({"env_name": "Lift", "pad": "x" * 3000})
    size = path.stat().st_size
    with open(path, "r+b") as handle:
        handle.seek(size - 4096)
        handle.write(bytes(4096))
    with pytest.raises(DatasetError, match=rf"{path}: cannot read the 'data' group"):
        RobomimicDataset(path)


def test_bad_arguments_raise_value_error(lift_file):
    path, _ = lift_file
    with pytest.raises(ValueError, match="chunk_len"):
        RobomimicDataset(path, chunk_len=0)
    with pytest.raises(ValueError, match="more than once"):
        RobomimicDataset(path, obs_keys=["object", "object-state"])


# --- mutations (hypothesis) -------------------------------------------------------------------------------


def _datasets(f: h5py.File) -> list[str]:
    names: list[str] = []
    f.visititems(lambda name, obj: names.append(name) if isinstance(obj, h5py.Dataset) else None)
    return sorted(names)


def _members(f: h5py.File) -> list[str]:
    names: list[str] = []
    f.visit(names.append)
    return sorted(names)


def _mutate(path: Path, kind: str, pick: int, fraction: float) -> None:
    """Applies one mutation; ``pick`` chooses the member and ``fraction`` the byte offset / value."""
    if kind in ("truncate", "corrupt"):
        data = bytearray(path.read_bytes())
        offset = int(fraction * (len(data) - 1))
        if kind == "truncate":
            path.write_bytes(bytes(data[:offset]))
        else:
            data[offset : offset + 8] = bytes(8 * [pick % 256])
            path.write_bytes(bytes(data))
        return
    with h5py.File(path, "r+") as f:
        if kind == "delete":
            members = _members(f)
            del f[members[pick % len(members)]]
            return
        if kind == "drop attribute":
            holders = [("data", "env_args"), *((f"data/{d}", "num_samples") for d in f["data"])]
            name, attr = holders[pick % len(holders)]
            del f[name].attrs[attr]
            return
        names = _datasets(f)
        name = names[pick % len(names)]
        array = f[name][()]
        new = {
            "int dtype": lambda: (
                array.astype(np.int64) if array.dtype.kind != "S" else np.zeros(len(array), int)
            ),
            "string dtype": lambda: np.full(array.shape, b"x", "S1"),
            "float32 dtype": lambda: array.astype(np.float32) if array.dtype.kind != "S" else array,
            "drop row": lambda: array[:-1],
            "add column": lambda: (
                np.concatenate([array, array[:, :1]], axis=1) if array.ndim >= 2 else array[:, None]
            ),
            "flatten": lambda: array.reshape(-1),
            "nan": lambda: np.full(array.shape, np.nan) if array.dtype.kind == "f" else array,
            "outlier": lambda: (
                np.where(np.arange(array.size).reshape(array.shape) == pick % array.size, 1e6, array)
                if array.dtype.kind == "f"
                else array
            ),
            "repeat name": lambda: np.concatenate([array, array[:1]]) if array.dtype.kind == "S" else array,
        }[kind]()
        _replace(f, name, new)


MUTATIONS = [
    "truncate",
    "corrupt",
    "delete",
    "drop attribute",
    "int dtype",
    "string dtype",
    "float32 dtype",
    "drop row",
    "add column",
    "flatten",
    "nan",
    "outlier",
    "repeat name",
]


@settings(max_examples=300 * fuzz_scale(), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    kind=st.sampled_from(MUTATIONS),
    pick=st.integers(0, 10_000),
    fraction=st.floats(0.0, 1.0),
)
def test_mutated_file_loads_or_raises_dataset_error(kind, pick, fraction):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "mutated.hdf5"
        write_robomimic(
            path,
            lengths=(3, 2),
            image_keys=["agentview_image"],
            image_hw=(4, 4),
            masks={"train": ["demo_0"], "valid": ["demo_1"]},
        )
        _mutate(path, kind, pick, fraction)
        try:
            ds = RobomimicDataset(
                path, image_keys=["agentview_image"], chunk_len=3, obs_horizon=2, split="train"
            )
        except DatasetError as err:
            assert str(path) in str(err)
            return
        batch = ds[torch.arange(len(ds))]
        assert batch["observation"].shape == (len(ds), 2, ds.meta["obs_dim"])
        assert batch["action"].shape == (len(ds), 3, ds.meta["action_dim"])
        assert batch["agentview_image"].shape == (len(ds), 2, *ds.meta["image_shapes"]["agentview_image"])
        assert ds.meta["image_shapes"]["agentview_image"][0] == 3
        assert torch.isfinite(batch["observation"]).all() and torch.isfinite(batch["action"]).all()
        assert batch["action_mask"][:, 0].all()
        assert json.loads(json.dumps(ds.meta)) == ds.meta


def test_observation_noise_touches_only_the_observation_and_is_reproducible():
    from tensordict import TensorDict

    from dm1.data import ObservationNoise

    def batch():
        return TensorDict({"observation": torch.zeros(4096, 2, 3), "action": torch.ones(4096, 4, 2)}, [4096])

    noisy = ObservationNoise(0.05, torch.Generator().manual_seed(3))(batch())
    assert noisy["observation"].std().item() == pytest.approx(0.05, rel=0.05)
    assert torch.equal(noisy["action"], torch.ones(4096, 4, 2))
    again = ObservationNoise(0.05, torch.Generator().manual_seed(3))(batch())
    assert torch.equal(noisy["observation"], again["observation"])  # drawn from the given generator only
    assert torch.equal(ObservationNoise(0.0)(batch())["observation"], torch.zeros(4096, 2, 3))
    with pytest.raises(KeyError, match="'state'"):
        ObservationNoise(0.1, key="state")(batch())
    for bad in (-0.1, float("nan")):
        with pytest.raises(ValueError, match="std"):
            ObservationNoise(bad)


def _point_actions_elsewhere(path: Path, other: Path, how: str) -> None:
    """Replace ``data/demo_0/actions`` of ``path`` by a reference to the same dataset in ``other``."""
    with h5py.File(path, "r+") as file:
        del file["data/demo_0/actions"]
        if how == "external":
            file["data/demo_0/actions"] = h5py.ExternalLink(str(other), "/data/demo_0/actions")
        else:
            with h5py.File(other, "r") as source:
                shape, dtype = source["data/demo_0/actions"].shape, source["data/demo_0/actions"].dtype
            layout = h5py.VirtualLayout(shape, dtype)
            layout[:] = h5py.VirtualSource(str(other), "data/demo_0/actions", shape)
            file["data/demo_0"].create_virtual_dataset("actions", layout)


@pytest.mark.parametrize(
    ("how", "message"),
    [("external", "is an external link to"), ("virtual", "is a virtual dataset reading")],
)
def test_data_read_from_another_file_is_refused_unless_asked_for(tmp_path, how, message):
    """An HDF5 external link or a virtual dataset that reads another file on the machine: one line naming
    the member and the other file, before anything is read; ``allow_outside_links=True`` reads it."""
    path, other = tmp_path / "demos.hdf5", tmp_path / "elsewhere.hdf5"
    write_robomimic(path)
    written = write_robomimic(other)
    _point_actions_elsewhere(path, other, how)
    with pytest.raises(DatasetError) as err:
        RobomimicDataset(path)
    text = str(err.value)
    assert f"'data/demo_0/actions' {message} {other}" in text and str(path) in text
    assert "--allow-outside-links" in text
    dataset = RobomimicDataset(path, allow_outside_links=True)
    assert dataset.demo_names and written["demo_0"]["actions"].shape[0] == 5


def test_a_lerobot_folder_with_a_symlink_out_is_refused(tmp_path):
    from dm1.data.lerobot_folder import LeRobotFolder

    fixture = Path(__file__).parent / "fixtures" / "lerobot_written"
    folder = tmp_path / "dataset"
    import shutil

    shutil.copytree(fixture, folder)
    outside = tmp_path / "outside.parquet"
    (parquet,) = sorted((folder / "data").glob("chunk-*/file-*.parquet"))[:1]
    shutil.move(parquet, outside)
    parquet.symlink_to(outside)
    with pytest.raises(DatasetError, match=r"a symbolic link out of the dataset folder"):
        LeRobotFolder(folder)
    assert LeRobotFolder(folder, allow_outside_links=True).demo_names
