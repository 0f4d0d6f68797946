"""PPO fine-tuning end to end on a tiny Lift policy: one chunk per env step, an iteration that depends
only on the weights it starts from (so --resume is exact), a fine-tuned policy that loads and evaluates
like any checkpoint, and the flags' checks."""

from __future__ import annotations

import csv
import re

import pytest
import torch
from tensordict import TensorDict

from dm1.finetune import FinetuneConfig, Finetuner, decision_env, iteration_seed, main
from dm1.finetune.ppo import CHECKPOINT_NAME, POLICY_NAME, _episode_stats
from dm1.recipe import run
from dm1.rollout_log import read_mcap_metadata
from dm1.train import load_checkpoint, load_policy
from tiny_recipe import TINY


@pytest.fixture(scope="module")
def pretrained(tmp_path_factory):
    """A tiny MF + Disp Lift policy (chunk 4, 2 executed actions), trained for 20 steps."""
    root = tmp_path_factory.mktemp("pretrained")
    run(
        TINY.with_(nfe=(1,), eval_episodes=1, mcap_episodes=0, act_steps=2, chunk_len=4),
        root / "run",
        root / "data",
    )
    return str(root / "run" / "checkpoint.pt")


def _config(pretrained, **changes) -> FinetuneConfig:
    base = dict(
        init=pretrained,
        iterations=2,
        decisions=6,
        num_envs=1,
        ppo_epochs=2,
        minibatch=3,
        max_episode_steps=8,
        critic_warmup=1,
        eval_episodes=0,
        bc_weight=0.1,
    )
    return FinetuneConfig(**(base | changes))


def test_one_env_step_executes_the_chunks_executed_actions_and_sums_their_reward(pretrained):
    loaded = load_policy(pretrained)
    env = decision_env(loaded, seed=3, max_episode_steps=8)
    td = env.reset()
    td["action"] = torch.zeros(2, loaded.spec.action_dim)  # act_steps actions, normalised
    out = env.step(td)
    assert int(out["next", "step_count"]) == 2 and out["next", "observation"].shape == td["observation"].shape
    assert out["next", "reward"].shape == (1,)
    env.close()


def test_resuming_a_run_continues_it_exactly(pretrained, tmp_path):
    """Two iterations straight, and one then --resume for the second: the same policy, to the bit."""
    straight = Finetuner(_config(pretrained), tmp_path / "straight")
    rows = straight.run(progress=False)
    assert [row["step"] for row in rows] == [1, 2] and rows[0]["loss_objective"] == 0.0  # critic warm-up
    Finetuner(_config(pretrained, iterations=1), tmp_path / "split").run(progress=False)
    resumed = Finetuner(_config(pretrained), tmp_path / "split", resume=True)
    assert resumed.iteration == 1
    resumed.run(progress=False)
    for name in (POLICY_NAME, CHECKPOINT_NAME):
        a, b = load_checkpoint(tmp_path / "straight" / name), load_checkpoint(tmp_path / "split" / name)
        weights = "ema" if name == POLICY_NAME else "actor"
        assert a[weights].keys() == b[weights].keys()
        for key in a[weights]:
            assert torch.equal(a[weights][key], b[weights][key]), (name, key)
    with (tmp_path / "split" / "train_log.csv").open() as handle:
        logged = list(csv.DictReader(handle))
    assert [row["step"] for row in logged] == ["1", "2"]
    assert float(logged[1]["kl_to_start"]) == pytest.approx(rows[1]["kl_to_start"])
    with pytest.raises(ValueError, match=r"another fine-tuning configuration \(differs in \['actor_lr'\]\)"):
        Finetuner(_config(pretrained, actor_lr=1e-3), tmp_path / "split", resume=True)


@pytest.mark.parametrize(
    "damage, message",
    [
        (lambda s: s["actor"].update({k: v.double() for k, v in s["actor"].items()}), "is torch.float64"),
        (lambda s: next(iter(s["critic"].values())).fill_(1e30), "critic weight"),
        (
            lambda s: next(iter(s["optimizer"]["state"].values()))["exp_avg"].fill_(float("nan")),
            "optimizer state 'exp_avg'",
        ),
        (
            lambda s: s["critic"].update(extra=torch.zeros(1)),
            "does not match this actor, critic or optimizer",
        ),
    ],
    ids=["float64 actor", "absurd critic", "nan optimizer", "unknown critic weight"],
)
def test_a_damaged_fine_tuning_checkpoint_is_refused_at_resume(pretrained, tmp_path, damage, message):
    from checkpoint_mutation import rewritten
    from dm1.train import CheckpointError

    Finetuner(_config(pretrained, iterations=1), tmp_path / "run").run(progress=False)
    path = tmp_path / "run" / CHECKPOINT_NAME
    rewritten(path, path, damage)
    with pytest.raises(CheckpointError, match=re.escape(message)) as refused:
        Finetuner(_config(pretrained), tmp_path / "run", resume=True)
    assert str(path) in str(refused.value)


def test_the_fine_tuned_policy_loads_like_any_checkpoint_and_says_how_it_was_made(
    pretrained, tmp_path, capsys
):
    argv = ["--out", str(tmp_path / "ft"), "--iterations", "1", "--decisions", "4", "--num-envs", "1"]
    argv += ["--minibatch", "2", "--max-episode-steps", "8", "--eval-episodes", "1", "--critic-warmup", "0"]
    argv += ["--keep-every", "1", "--mcap-episodes", "1"]
    rows = main(FinetuneConfig(name="ft_tiny", init=pretrained), argv)
    assert len(rows) == 1 and rows[0]["exploration_std"] == pytest.approx(0.05, abs=0.01)
    loaded, start = load_policy(tmp_path / "ft" / POLICY_NAME), load_policy(pretrained)
    assert loaded.spec == start.spec and loaded.extra["finetune"]["config"]["name"] == "ft_tiny"
    assert (tmp_path / "ft" / "eval_nfe1.json").exists()
    (log,) = (tmp_path / "ft" / "mcap").glob("*.mcap")  # the evaluation's episode, for Foxglove
    user = read_mcap_metadata(log)["dm1.user"]
    assert (user["task"], user["method"], user["nfe"]) == ("lift", "ft_tiny", "1")
    (exploring,) = (tmp_path / "ft" / "mcap" / "iteration_00001").glob("*.mcap")  # at the kept snapshot
    user = read_mcap_metadata(exploring)["dm1.user"]
    assert (user["method"], user["length"]) == ("ft_tiny_exploring", "8")
    with pytest.raises(SystemExit):  # the folder holds a run: --resume or --overwrite
        main(FinetuneConfig(name="ft_tiny", init=pretrained), argv)
    assert "holds a fine-tuning run" in capsys.readouterr().err


def test_episode_statistics_count_the_episodes_that_ended_in_the_batch():
    done = torch.tensor([[False, True, False, True], [False, False, False, False]])
    success = torch.tensor([[False, True, False, False], [False, False, False, False]])
    reward = success.float()
    batch = TensorDict(
        {"next": {"done": done[..., None], "success": success[..., None], "reward": reward[..., None]}},
        [2, 4],
    )
    assert _episode_stats(batch) == {"episodes": 2, "success_rate": 0.5, "return": 0.5}


@pytest.mark.parametrize(
    ("objective", "name", "sampler", "nfe"), [("reflow", "rf", "euler", 3), ("shortcut", "sc", "shortcut", 2)]
)
def test_multi_step_reflow_and_shortcut_policies_fine_tune_through_the_same_loop(
    objective, name, sampler, nfe, tmp_path
):
    """A K-step policy is the same stochastic actor (the chain from the stored noise, K network calls):
    a run goes through, and its fine-tuned policy keeps its sampler and K (that PPO's gradient reaches
    a K-step chain's network: ``tests/test_finetune.py``)."""
    recipe = TINY.with_(
        name=name, objective=objective, dispersion=None, nfe=(nfe,), eval_episodes=1, mcap_episodes=0
    )
    run(recipe.with_(act_steps=2, chunk_len=4), tmp_path / "pretrained", tmp_path / "data")
    config = _config(str(tmp_path / "pretrained" / "checkpoint.pt"), critic_warmup=0, iterations=1)
    start = load_policy(config.init)
    (row,) = Finetuner(config, tmp_path / "ft").run(progress=False)
    assert row["decisions"] == config.decisions and row["exploration_std"] > 0
    tuned = load_policy(tmp_path / "ft" / POLICY_NAME)
    assert (tuned.spec.sampler, tuned.policy.nfe) == (sampler, nfe) == (start.spec.sampler, start.policy.nfe)


def test_a_run_with_the_dispersive_term_logs_it_after_the_critic_warm_up(pretrained, tmp_path):
    rows = Finetuner(_config(pretrained, dispersion_weight=0.5), tmp_path / "run").run(progress=False)
    assert rows[0]["loss_dispersive"] == 0.0 and rows[1]["loss_dispersive"] < 0  # warm-up: critic only
    with open(tmp_path / "run" / "train_log.csv") as f:
        assert "loss_dispersive" in next(csv.reader(f))


def test_bad_settings_are_refused_by_name():
    with pytest.raises(ValueError, match="freeze_encoder keeps fixed"):
        FinetuneConfig(init="x", dispersion_weight=0.1, freeze_encoder=True)
    with pytest.raises(ValueError, match="multiple of num_envs"):
        FinetuneConfig(init="x", decisions=5, num_envs=2)
    with pytest.raises(ValueError, match="min_std < init_std < max_std"):
        FinetuneConfig(init="x", init_std=0.3)
    with pytest.raises(ValueError, match="gamma must be in"):
        FinetuneConfig(init="x", gamma=1.5)
    with pytest.raises(ValueError, match="reaches the evaluation seeds"):
        iteration_seed(7, 0)


def test_a_non_finite_batch_stops_the_run_and_keeps_the_last_checkpoint(pretrained, tmp_path, monkeypatch):
    """A critic gone NaN (as from a damaged state) stops fine-tuning with one error naming the iteration and
    the key, before an update or a checkpoint: the last good ``finetune.pt`` is the one on disk."""
    from dm1.train import NonFiniteLossError

    out = tmp_path / "ft"
    Finetuner(_config(pretrained, iterations=1), out).run(progress=False)
    before = (out / CHECKPOINT_NAME).read_bytes()
    tuner = Finetuner(_config(pretrained), out, resume=True)
    with torch.no_grad():
        tuner.critic.module[-1].bias.fill_(float("nan"))
    with pytest.raises(
        NonFiniteLossError, match=r"iteration 1: the collected batch's 'advantage' is not finite"
    ):
        tuner.run(progress=False)
    assert (out / CHECKPOINT_NAME).read_bytes() == before


def test_every_fine_tuning_recipe_names_itself_and_starts_from_a_policy_of_its_task():
    import runpy
    from pathlib import Path

    recipes = sorted((Path(__file__).resolve().parents[1] / "recipes").glob("ft_*.py"))
    assert {p.stem for p in recipes} >= {"ft_mf_disp_square", "ft_mf_disp_transport"}
    for path in recipes:
        recipe = runpy.run_path(str(path))["RECIPE"]
        assert isinstance(recipe, FinetuneConfig) and recipe.name == path.stem, path
        start = load_policy(Path(__file__).resolve().parents[1] / recipe.init)
        assert path.stem.endswith(f"_{start.spec.task}") and start.spec.nfe == 1, path
