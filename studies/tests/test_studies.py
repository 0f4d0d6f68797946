"""The study programs under studies/ run on a tiny trained policy; the plain-torch DDPM page samples
exactly and serves over dm1's policy-process protocol; the plain-torch PPO page scores what it collected."""

from __future__ import annotations

import sys
from pathlib import Path

import loss_curves
import numpy as np
import plain_ddpm
import plain_ppo
import pytest
import torch
from action_fit import action_fit

from tiny_recipe import TINY


def test_action_fit_measures_a_policy_against_its_demonstrations(tmp_path):
    from dm1.recipe import demonstrations, load_dataset, train_policy

    data = demonstrations(TINY, tmp_path / "data")
    train_policy(TINY, load_dataset(TINY, data), tmp_path / "run", progress=False)
    checkpoint = str(tmp_path / "run" / "checkpoint.pt")
    fit = action_fit(checkpoint, str(data), None, 2, chunks=16, seed=0)
    assert fit["chunks"] == 16 and fit["nfe"] == 2 and 0 < fit["masked_mse"] < 10
    assert action_fit(checkpoint, str(data), None, 2, chunks=16, seed=0) == fit  # seeded
    assert (
        action_fit(checkpoint, str(data), None, 2, chunks=16, seed=0, first=1)["masked_mse"]
        != fit["masked_mse"]
    )
    with pytest.raises(ValueError, match="a flow network"):
        action_fit(checkpoint, str(data), "ddim", 1, chunks=16, seed=0)


@pytest.mark.parametrize("nfe", [100, 10, 1])
def test_the_plain_ddpm_page_samples_a_point_mass_exactly(nfe):
    """With the exact noise of a point mass ``c``, DDPM over 100 levels and DDIM at any NFE end at ``c``
    (to float32's rounding at the last level, where ``sqrt(alpha_bar)`` is 5e-4)."""
    c = torch.linspace(-0.9, 0.9, plain_ddpm.HORIZON * 3).reshape(1, plain_ddpm.HORIZON, 3)
    abar = plain_ddpm.alpha_bars()

    def oracle(x, k, obs):
        a = abar[k][:, None, None]
        return (x - a.sqrt() * c) / (1 - a).sqrt()

    out = plain_ddpm.sample(oracle, torch.zeros(4, 5), 3, nfe, torch.Generator().manual_seed(0))
    torch.testing.assert_close(out, c.expand(4, -1, -1), atol=1e-3, rtol=0)


def test_the_plain_ddpm_windows_repeat_a_demos_first_and_last_frames():
    frames, actions = torch.arange(10.0)[:, None], torch.arange(10.0)[:, None] + 100
    windows = torch.tensor(
        [[3, 4, 9], [7, 4, 9]]
    )  # a demo of frames 4..9: one window before its start, one at its end
    obs, chunks = plain_ddpm.batch(frames, actions, windows, torch.tensor([0, 1]))
    assert obs[:, :, 0].tolist() == [[4, 4], [7, 8]]
    assert chunks[0, :3, 0].tolist() == [104, 104, 105] and chunks[1, 2:, 0].unique().tolist() == [109]


def test_the_plain_ddpm_page_trains_and_serves_over_dm1s_protocol(tmp_path):
    """A few steps on a Lift file, then the checkpoint answers dm1's hello with its contract and an act
    with a chunk of 8 actions in the demonstrations' raw range, from the same seed the same chunk."""
    from tensordict import TensorDict

    from dm1.eval.remote import load_command
    from robomimic_fixture import write_robomimic

    written = write_robomimic(tmp_path / "lift.hdf5", (20, 18))
    out = tmp_path / "plain.pt"
    args = ["train", "--data", str(tmp_path / "lift.hdf5"), "--out", str(out), "--task", "lift"]
    plain_ddpm.main([*args, "--steps", "100", "--batch", "8", "--dims", "8", "16"])
    assert (tmp_path / "plain_train_log.csv").read_text().startswith("step,loss,seconds\n100,")
    script = Path(plain_ddpm.__file__)
    loaded = load_command(f"{sys.executable} {script} serve --checkpoint {out} --nfe 10", timeout_s=120)
    spec = loaded.spec
    assert (spec.task, spec.chunk_len, spec.action_dim, spec.obs_dim, spec.obs_horizon) == (
        "lift",
        8,
        7,
        19,
        2,
    )
    assert spec.obs_keys == ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object")
    demo = written["demo_0"]
    observation = torch.from_numpy(np.concatenate([demo[k] for k in spec.obs_keys], 1)[:2])

    def act():
        torch.manual_seed(0)  # the per-row seeds dm1 sends
        return loaded.policy(TensorDict({"observation": observation.expand(3, 2, 19).float()}, [3]))["action"]

    act, again = act(), act()
    torch.testing.assert_close(act, again, rtol=0, atol=0)
    actions = np.concatenate([written[f"demo_{i}"]["actions"] for i in range(2)])
    assert act.shape == (3, 8, 7)
    assert (act.numpy() >= actions.min(0) - 1e-5).all() and (act.numpy() <= actions.max(0) + 1e-5).all()
    loaded.policy.close()


def test_loss_curves_reads_the_three_logs_and_averages_per_window(tmp_path):
    (tmp_path / "dm1.csv").write_text("step,lr,loss_ddpm\n36,1e-5,1.0\n72,1e-5,0.5\n108,1e-5,0.2\n")
    (tmp_path / "plain.csv").write_text("step,loss,seconds\n100,0.8,1.0\n")
    (tmp_path / "lerobot.log").write_text(
        "Training: 4%\rINFO ot_train.py:435 step:50 smpl:13K ep:52 loss:1.145 grdn:1.372 lr:5.1e-06\n"
        "INFO ot_train.py:435 step:150 smpl:38K ep:1 loss:0.300 grdn:1.0 lr:1e-05\n"
    )
    curves = {
        "dm1": loss_curves.dm1_log(tmp_path / "dm1.csv"),
        "plain": loss_curves.plain_log(tmp_path / "plain.csv"),
        "lerobot": loss_curves.lerobot_log(tmp_path / "lerobot.log"),
    }
    assert curves["lerobot"] == {50: 1.145, 150: 0.3}
    rows = loss_curves.windows(curves, 100)
    assert rows[0] == {"step": 100, "dm1": 0.75, "plain": 0.8, "lerobot": 1.145}
    assert rows[1] == {"step": 200, "dm1": 0.2, "plain": None, "lerobot": 0.3}


def test_the_plain_ppo_page_scores_its_collected_actions_exactly_and_writes_a_dm1_policy(tmp_path):
    """Before the first update the ratio is 1 (the recomputed chunk equals the collected one: no clip,
    no KL), GAE cuts its traces at episode ends, and the result evaluates as a dm1 policy."""
    import csv

    from dm1.eval import load_policy

    batch = {
        "reward": torch.tensor([0.0, 1.0, 0.0]),
        "terminal": torch.tensor([False, True, False]),
        "end": torch.tensor([False, True, True]),
        "obs": torch.zeros(3, 2),
        "next_obs": torch.zeros(3, 2),
    }
    adv, _ = plain_ppo.advantages(batch, lambda obs: torch.zeros(obs.shape[0]), 0.5, 1.0)
    torch.testing.assert_close(adv, torch.tensor([0.5, 1.0, 0.0]))  # 0 + 0.5 * 1; 1; the next trace: 0
    out = tmp_path / "ppo"
    zoo = Path(__file__).resolve().parents[2] / "zoo" / "square_mf_disp.pt"
    argv = [
        "--init",
        str(zoo),
        "--iterations",
        "1",
        "--decisions",
        "8",
        "--minibatch",
        "4",
        "--critic-warmup",
        "1",
    ]
    plain_ppo.main(["train", *argv, "--out", str(out)])
    with (out / "log.csv").open() as f:
        row = next(csv.DictReader(f))
    assert float(row["clip_fraction"]) == 0 and abs(float(row["approx_kl"])) < 1e-6
    assert load_policy(out / "policy.pt").spec.task == "square"
