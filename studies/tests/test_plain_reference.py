"""The plain-torch page (``studies/plain_reference.py``): the observation order it reads, and its image
mode (``--cameras``): what it reads from a robomimic file, that its CNNs learn through the MeanFlow loss, and the policy it hands to dm1.eval."""

from __future__ import annotations

import numpy as np
import plain_reference as page
import pytest
import torch
from tensordict import TensorDict

from dm1.tasks import get_task
from robomimic_fixture import write_robomimic

ARM = {"robot0_eef_pos": 3, "robot0_eef_quat": 4, "robot0_gripper_qpos": 2}
SIZE = 36  # the smallest side the CNN's three convolutions accept


@pytest.fixture
def image_file(tmp_path):
    path = tmp_path / "demos.hdf5"
    written = write_robomimic(
        path,
        (5, 3),
        env_name="PickPlaceCan",
        obs_dims={**ARM, "object": 14},
        image_keys=("agentview_image", "robot0_eye_in_hand_image"),
        image_hw=(SIZE, SIZE),
    )
    return str(path), written


def test_image_mode_reads_proprioception_and_every_frame_channels_first(image_file):
    path, written = image_file
    obs, chunks, _ = page.load(path, horizon=2, history=2, objects=False)
    assert obs.shape == (8, 2, 9) and chunks.shape == (8, 2, 7)  # no "object" in image mode
    images = page.load_images(path, ["agentview", "robot0_eye_in_hand"])
    for camera, frames in images.items():
        raw = np.concatenate([written[d][f"{camera}_image"] for d in ("demo_0", "demo_1")])
        assert frames.dtype == torch.uint8 and frames.shape == (8, 3, SIZE, SIZE)
        assert torch.equal(frames, torch.from_numpy(raw).permute(0, 3, 1, 2))
    index = page.history_index([5, 3], 2)  # [previous, current], each demo's first frame repeated
    assert index.tolist() == [[0, 0], [0, 1], [1, 2], [2, 3], [3, 4], [5, 5], [5, 6], [6, 7]]


def test_random_shift_translates_each_image_by_at_most_the_padding():
    torch.manual_seed(0)
    x = torch.arange(2 * 3 * 10 * 10, dtype=torch.float32).view(2, 3, 10, 10)
    padded = torch.nn.functional.pad(x, (2,) * 4, mode="replicate")
    shifted = page.random_shift(x, pad=2)
    for b in range(2):
        crops = [padded[b, :, i : i + 10, j : j + 10] for i in range(5) for j in range(5)]
        assert any(torch.equal(shifted[b], crop) for crop in crops)
    assert not torch.equal(page.random_shift(x, pad=2), page.random_shift(x, pad=2))


def test_the_cnns_get_gradient_through_the_meanflow_jvp_loss():
    """The encoder runs outside the JVP (the observation has no tangent); the loss must still reach
    every one of its parameters."""
    torch.manual_seed(0)
    encoder = page.Encoder(["agentview", "robot0_eye_in_hand"], SIZE)
    net = page.Net(2 * (9 + 2 * 64), horizon=4, action_dim=7)
    images = {c: torch.randint(0, 256, (6, 2, 3, SIZE, SIZE), dtype=torch.uint8) for c in encoder.cnns}
    cond = encoder(torch.randn(6, 2, 9), images)
    page.loss_fn(net, cond, torch.rand(6, 4, 7) * 2 - 1, "mf").backward()
    for name, param in encoder.named_parameters():
        assert param.grad is not None and param.grad.abs().sum() > 0, name


def test_the_image_policy_reads_the_env_keys_with_any_batch_shape():
    torch.manual_seed(0)
    encoder = page.Encoder(["agentview"], SIZE)
    policy = page.Policy(page.Net(9 + 64, horizon=4, action_dim=7), 1, "mf", encoder).eval()
    assert policy.in_keys == ["observation", "agentview_image"]
    td = TensorDict(
        {
            "observation": torch.randn(2, 3, 1, 9),
            "agentview_image": torch.randint(0, 256, (2, 3, 1, 3, SIZE, SIZE), dtype=torch.uint8),
        },
        batch_size=[2, 3],
    )
    torch.manual_seed(1)
    first = policy(td.clone())["action"]
    assert first.shape == (2, 3, 4, 7) and first.abs().max() <= 1
    torch.manual_seed(1)
    assert torch.equal(policy(td.clone())["action"], first)  # eval mode: no random shift


@pytest.mark.parametrize("task", ["can", "transport"])
def test_plain_reference_concatenates_the_observation_in_the_env_order(task, tmp_path):
    """The page reads each arm's keys, then the objects, in the order of the env's
    ``observation`` (dm1.tasks), and normalises every value into [-1, 1]."""
    spec = get_task(task)
    widths = {"eef_pos": 3, "eef_quat": 4, "gripper_qpos": 2}
    dims = {f"robot{i}_{k}": w for i in range(len(spec.robots)) for k, w in widths.items()}
    dims["object"] = spec.obs_dim - sum(dims.values())
    path = tmp_path / "demos.hdf5"
    written = write_robomimic(path, (5, 3), obs_dims={**dims, "robot0_joint_pos": 7}, action_dim=7)
    env_keys = [key.replace("object-state", "object") for key in spec.low_dim_keys]
    obs, chunks, stats = page.load(str(path), horizon=2)
    assert obs.shape == (8, 1, spec.obs_dim) and chunks.shape == (8, 2, 7)
    raw = np.concatenate([written["demo_0"][key] for key in env_keys], 1)
    lo, hi = stats["observation"]
    np.testing.assert_allclose(obs[:5, 0].numpy(), 2 * (raw - lo) / (hi - lo) - 1, rtol=1e-5, atol=1e-6)
    assert obs.abs().max() <= 1 + 1e-6
    history, _, _ = page.load(str(path), horizon=2, history=2)  # [previous, current]
    assert history.shape == (8, 2, spec.obs_dim) and torch.equal(history[:, 1], obs[:, 0])
    assert torch.equal(history[1:5, 0], obs[:4, 0]) and torch.equal(history[0, 0], obs[0, 0])
    assert torch.equal(history[5, 0], obs[5, 0])  # the second demo starts with its own first frame
