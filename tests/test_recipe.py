"""A recipe end to end at toy scale: demonstrations, training, checkpoint, evaluation JSON, MCAP."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from checkpoint_mutation import rewritten
from dm1.recipe import QUICK_LOW_DIM, RecipeError, check_resume, configure, run
from dm1.train import CheckpointError, load_policy
from tiny_recipe import TINY


def test_recipe_runs_end_to_end(tmp_path):
    out = tmp_path / "run"
    results = run(TINY, out, tmp_path / "data")
    assert [r["nfe"] for r in results] == [1, 2]
    assert (tmp_path / "data" / "lift_low_dim_3.hdf5").exists()
    for nfe in (1, 2):
        data = json.loads((out / f"eval_nfe{nfe}.json").read_text())
        assert data["episodes"] == 2 and data["method"] == "mf_disp" and data["nfe"] == nfe
        assert 0.0 <= data["success_ci95"][0] <= data["success_rate"] <= data["success_ci95"][1] <= 1.0
    assert len(list((out / "mcap").glob("*.mcap"))) == 1
    assert (out / "train_log.csv").read_text().count("\n") > 1
    trained = load_policy(out / "checkpoint.pt")
    assert trained.spec.sampler == "meanflow" and trained.normalizer is not None
    assert trained.extra["recipe"]["dispersion"] == "infonce_l2"
    rows_before = (out / "train_log.csv").read_text()
    with pytest.raises(RecipeError, match="holds a run's checkpoint"):  # a finished run is kept...
        run(TINY.with_(nfe=(1,)), out, tmp_path / "data")
    run(TINY.with_(nfe=(1,)), out, tmp_path / "data", overwrite=True)  # ...unless asked to replace it
    assert (out / "train_log.csv").read_text().count("\n") == rows_before.count("\n")


def test_image_recipe_renders_its_demos_once_and_logs_camera_frames(tmp_path):
    """The image Can recipe at toy scale (36 px, the smallest image its CNNs take): low-dim demos, their
    two cameras rendered from the states into the image file (made once), a policy that reads the
    cameras and the 9 proprioceptive values only, and MCAP logs with a camera topic per camera."""
    from mcap.reader import make_reader

    from dm1.data.render_demos import rendered_cameras
    from dm1.recipe.presets import preset

    tiny = preset("mf_disp_image", "can").with_(
        demos=2, image_size=36, train_steps=3, batch_size=8, image_embed=16, vit_heads=2, cond_dim=16,
        width=32, depth=1, nfe=(1,), eval_episodes=1, max_episode_steps=6, num_envs=1, mcap_episodes=1,
    )  # fmt: skip
    data = tmp_path / "data"
    run(tiny, tmp_path / "run", data)
    image_file = data / "can_image_2_noise0.1_agentview+robot0_eye_in_hand_36px.hdf5"
    assert {p.name for p in data.iterdir()} == {"can_low_dim_2_noise0.1.hdf5", image_file.name}
    assert rendered_cameras(image_file)["cameras"] == ["agentview", "robot0_eye_in_hand"]
    spec = load_policy(tmp_path / "run" / "checkpoint.pt").spec
    assert spec.cameras == ("agentview", "robot0_eye_in_hand") and spec.obs_dim == 9
    assert "object" not in spec.obs_keys
    stamp = image_file.stat().st_mtime_ns
    run(tiny.with_(seed=1), tmp_path / "run2", data)  # the rendered file is reused, not redrawn
    assert image_file.stat().st_mtime_ns == stamp
    (log,) = (tmp_path / "run" / "mcap").glob("*.mcap")
    with log.open("rb") as file:
        topics = {channel.topic for _, channel, _ in make_reader(file).iter_messages()}
    assert {"/camera/agentview", "/camera/robot0_eye_in_hand"} <= topics


def test_recipe_validation_and_foreign_checkpoint(tmp_path):
    with pytest.raises(ValueError, match="unknown objective"):
        TINY.with_(objective="mf")
    with pytest.raises(ValueError, match="unknown dispersion"):
        TINY.with_(dispersion="l1")
    with pytest.raises(ValueError, match=r"ReFlowLoss \(objective 'reflow'\) takes no option\(s\) \['jvp'\]"):
        TINY.with_(objective="reflow", options={"jvp": "fused"})
    with pytest.raises(ValueError, match=r"options\['time_sampler'\] must be a plain value"):
        TINY.with_(options={"time_sampler": object()})
    with pytest.raises(ValueError, match=r"unknown task 'sqare' \(did you mean 'square'\?\)"):
        TINY.with_(task="sqare")
    for field, value in [
        ("alpha", float("nan")),
        ("alpha", -1.0),
        ("train_steps", 0),
        ("nfe", ()),
        ("nfe", (1, 0)),
    ]:
        with pytest.raises(ValueError, match=field):
            TINY.with_(**{field: value})
    (tmp_path / "x.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match=r"x\.pt"):
        load_policy(tmp_path / "x.pt")


def test_command_line_overrides():
    base = TINY.with_(quick=QUICK_LOW_DIM)
    recipe, _ = configure(base, ["--quick", "--task", "can", "--alpha", "0.1", "--nfe", "1", "5"])
    assert (recipe.task, recipe.objective.alpha, recipe.evaluation.nfe, recipe.training.train_steps) == (
        "can",
        0.1,
        (1, 5),
        3000,
    )
    recipe, args = configure(
        base, ["--chunk-len", "8", "--act-steps", "6", "--train-steps", "7", "--out", "x"]
    )
    assert (recipe.data.chunk_len, recipe.evaluation.act_steps, recipe.training.train_steps, args.out) == (
        8,
        6,
        7,
        "x",
    )


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--task", "sqare"], "unknown task 'sqare' (did you mean 'square'?)"),
        (["--nfe", "0"], "--nfe: must be one or more step counts >= 1, got (0,)"),
        (["--train-steps", "0"], "--train-steps: must be >= 1, got 0"),
        (["--alpha", "-1"], "--alpha: must be finite and >= 0, got -1"),
        (["--alpha", "nan"], "--alpha: must be finite and >= 0, got nan"),
        (["--demos", "two"], "--demos: expected an integer, got 'two'"),
        (["--act-steps", "6"], "--act-steps: must be in [1, chunk_len=4], got 6"),
        (["--chunk-len", "2", "--act-steps", "3"], "error: act_steps must be in [1, chunk_len=2], got 3"),
        (["--layer-norm", "maybe"], "--layer-norm: expected true or false, got 'maybe'"),
        (["--options", "[1]"], "--options: expected a JSON object {...}, got '[1]'"),
        (["--dispersion", "l2"], "--dispersion: invalid choice: 'l2'"),
        (["--width", "0"], "--width: must be an integer >= 1, got 0"),
    ],
)
def test_bad_command_lines_are_usage_errors(argv, message, capsys):
    with pytest.raises(SystemExit) as stop:
        configure(TINY, argv)
    assert stop.value.code == 2 and message in capsys.readouterr().err


def test_alpha_on_a_recipe_without_dispersion_is_refused(capsys):
    with pytest.raises(SystemExit):
        configure(TINY.with_(name="mf", dispersion=None), ["--alpha", "0.1"])
    assert "recipe 'mf' has no dispersion" in capsys.readouterr().err


def test_bad_command_line_fails_before_any_work(tmp_path, monkeypatch, capsys):
    import dm1.recipe

    monkeypatch.setattr(
        dm1.recipe.runner, "demonstrations", lambda *a: pytest.fail("demonstrations were made")
    )
    with pytest.raises(SystemExit):
        dm1.recipe.main(TINY, ["--alpha", "nan", "--out", str(tmp_path / "run")])
    assert not (tmp_path / "run").exists()


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    """A trained TINY run (no evaluation): its output folder and demonstration file."""
    from dm1.recipe import demonstrations, load_dataset, train_policy

    root = tmp_path_factory.mktemp("tiny")
    data = demonstrations(TINY, root / "data")
    train_policy(TINY, load_dataset(TINY, data), root / "run", progress=False)
    return root / "run", data


def test_resume_refuses_a_missing_checkpoint_or_another_configuration(tiny_checkpoint, tmp_path):
    out, _ = tiny_checkpoint
    with pytest.raises(RecipeError, match=r"no checkpoint .*leave out --resume"):
        check_resume(TINY, tmp_path / "empty")
    rf = TINY.with_(name="rf", objective="reflow", dispersion=None)
    with pytest.raises(RecipeError, match="objective: checkpoint 'meanflow', asked 'reflow'") as err:
        check_resume(rf, out)
    assert "dispersion: checkpoint 'infonce_l2', asked None" in str(err.value)
    with pytest.raises(RecipeError, match=r"alpha: checkpoint 0\.5, asked 0\.1"):
        check_resume(TINY.with_(alpha=0.1), out)
    check_resume(TINY.with_(nfe=(5,), eval_episodes=9, train_steps=40), out)  # evaluation / longer: fine
    check_resume(TINY.with_(nfe=(1, 10), samplers=("meanflow", "euler")), out)  # other evaluation rows: fine


def test_resume_mismatch_stops_the_command_line(tiny_checkpoint, capsys):
    import dm1.recipe

    out, data = tiny_checkpoint
    with pytest.raises(SystemExit) as stop:
        dm1.recipe.main(TINY, ["--resume", "--seed", "3", "--out", str(out), "--data-dir", str(data.parent)])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and "error: " in err and "seed: checkpoint 0, asked 3" in err
    assert len(err.strip().splitlines()) == 1  # one line, no traceback


def test_demonstrations_of_another_task_are_refused(tiny_checkpoint):
    from dm1.data import DatasetError
    from dm1.recipe import load_dataset

    _, data = tiny_checkpoint
    with pytest.raises(
        DatasetError, match=r"lift_low_dim_3\.hdf5: demonstrations of env 'Lift' \(task 'lift'\).*'can'"
    ):
        load_dataset(TINY.with_(task="can"), data)


def test_the_documented_evaluation_example_runs(tiny_checkpoint, tmp_path):
    """The ``python -m dm1.eval`` example of docs/recipes.md, on the tiny Lift checkpoint (shorter)."""
    import re
    import shlex

    from dm1.eval.cli import main as eval_main

    text = (Path(__file__).resolve().parents[1] / "docs" / "recipes.md").read_text()
    command = re.search(r"^python -m dm1\.eval (.+?)(?:#.*)?$", text.replace("\\\n", ""), re.M).group(1)
    out, _ = tiny_checkpoint
    argv = shlex.split(command.replace("runs/mf_disp_square", str(tmp_path)))
    argv[argv.index("--checkpoint") + 1] = str(out / "checkpoint.pt")
    argv[argv.index("--episodes") + 1] = "2"
    data = eval_main([*argv, "--max-episode-steps", "6", "--quiet"])
    assert data["task"] == "lift" and data["episodes"] == 2 and data["seed"] == 7
    assert (tmp_path / "eval_seed7.json").exists()
    assert len(list((tmp_path / "eval_seed7_mcap").glob("*.mcap"))) == 2


def _cast_first(weights: dict, dtype) -> None:
    key = next(k for k, v in weights.items() if v.is_floating_point())
    weights[key] = weights[key].to(dtype)


def test_loading_for_evaluation_refuses_what_would_run_wrong(tiny_checkpoint, tmp_path):
    out, _ = tiny_checkpoint
    path = out / "checkpoint.pt"
    cases = [
        (lambda s: s.update(ema=None), r"no EMA weights"),
        (lambda s: s["extra"].update(normalizer=None), r"no normaliser"),
        (lambda s: next(iter(s["ema"].values())).fill_(float("inf")), r"ema weight '.*' has non-finite"),
        (lambda s: s["extra"]["policy_spec"].update(width="wide"), r"malformed policy_spec or normalizer"),
        (lambda s: s["extra"]["policy_spec"].update(nfe=0), r"PolicySpec.nfe must be an integer >= 1"),
        (lambda s: s["extra"]["normalizer"].update(eps=-1e-6), r"eps must be finite and > 0"),
        (
            lambda s: _cast_first(s["ema"], torch.float16),
            r"weight '.*' is torch.float16, the network's is torch.float32",
        ),
        (
            lambda s: s["extra"]["policy_spec"].update(sampler="euler"),
            r"sampler 'euler' is not .* 'meanflow' .*'meanflow'",
        ),
        (
            lambda s: s["extra"]["policy_spec"].update(method="rf"),
            r"method label 'rf' is not its recipe's name",
        ),
        (lambda s: s["extra"]["policy_spec"].update(task="can"), r"task 'can' is not its recipe's 'lift'"),
        (
            lambda s: s["extra"]["policy_spec"].update(obs_keys=s["extra"]["policy_spec"]["obs_keys"][::-1]),
            r"observation keys \['object', .*\] are not those its recipe trained on, task 'lift'",
        ),
        (
            lambda s: (
                s["extra"]["policy_spec"].update(task="door"),
                s["extra"]["recipe"].update(task="door"),
            ),
            r"unknown task 'door'",
        ),
    ]
    for change, message in cases:
        bad = rewritten(path, tmp_path / "bad.pt", change)
        with pytest.raises(CheckpointError, match=rf"bad\.pt: .*{message}"):
            load_policy(bad)
    load_policy(rewritten(path, tmp_path / "raw.pt", lambda s: s.update(ema=None)), use_ema=False)


def test_resume_on_other_demonstrations_is_refused(tiny_checkpoint, tmp_path):
    import shutil

    import h5py

    from dm1.recipe import load_dataset, train_policy

    out, data = tiny_checkpoint
    run_dir, other = tmp_path / "run", tmp_path / data.name
    shutil.copytree(out, run_dir)
    shutil.copy(data, other)
    with h5py.File(other, "r+") as file:
        file["data/demo_0/actions"][0, 0] = 0.123  # same size, same names: only the content differs
    with pytest.raises(RecipeError, match="was trained on other demonstrations"):
        train_policy(TINY, load_dataset(TINY, other), run_dir, resume=True, progress=False)
    train_policy(
        TINY, load_dataset(TINY, data), run_dir, resume=True, progress=False
    )  # the same data resumes
    damaged = tmp_path / "damaged"
    shutil.copytree(out, damaged)
    rewritten(
        damaged / "checkpoint.pt",
        damaged / "checkpoint.pt",
        lambda s: s["extra"]["policy_spec"].update(width=64),
    )
    with pytest.raises(RecipeError, match="stores a policy_spec that differs"):
        train_policy(TINY, load_dataset(TINY, data), damaged, resume=True, progress=False)


def test_init_from_starts_a_new_configuration_from_old_weights(tiny_checkpoint, tmp_path, capsys):
    from dm1.recipe import load_dataset, train_policy

    out, data = tiny_checkpoint
    longer = TINY.with_(alpha=0.1, train_steps=5)
    trainer, _ = train_policy(
        longer, load_dataset(longer, data), tmp_path / "new", progress=False, init_from=out / "checkpoint.pt"
    )
    assert trainer.step == 5 and trainer.extra_state["init_from"] == str(out / "checkpoint.pt")
    with pytest.raises(SystemExit):
        configure(TINY, ["--resume", "--init-from", str(out / "checkpoint.pt")])
    assert "give one" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        configure(TINY, ["--init-from", str(tmp_path / "none.pt")])
    assert "no checkpoint file" in capsys.readouterr().err


def test_a_recipe_trains_on_a_users_own_file(tiny_checkpoint, tmp_path, monkeypatch, capsys):
    import shutil

    import dm1.recipe

    _, data = tiny_checkpoint
    mine = shutil.copy(data, tmp_path / "my_lift_demos.hdf5")
    monkeypatch.setattr(
        dm1.recipe.runner, "demonstrations", lambda *a: pytest.fail("demonstrations were made")
    )
    out = tmp_path / "run"
    results = dm1.recipe.main(TINY.with_(nfe=(1,), mcap_episodes=0), ["--data", str(mine), "--out", str(out)])
    assert [r["nfe"] for r in results] == [1]
    assert (
        load_policy(out / "checkpoint.pt").extra["data"]
        == dm1.recipe.load_dataset(TINY, Path(mine)).fingerprint()
    )
    for argv, message in [
        (["--data", str(tmp_path / "none.hdf5")], "--data: no file"),
        (["--data", str(mine), "--demos", "5"], "leave out --demos"),
    ]:
        with pytest.raises(SystemExit):
            configure(TINY, argv)
        assert message in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        dm1.recipe.main(TINY, ["--data", str(mine), "--task", "can", "--out", str(tmp_path / "can")])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "task 'lift'), but the recipe's task is 'can' (to train on them: --task lift)" in err
    assert not (tmp_path / "can").exists()


def test_a_file_with_other_observation_sizes_is_refused_by_the_parser(tiny_checkpoint, tmp_path, capsys):
    """Same keys, other sizes (here the object state cut to 8 features): refused before any work, naming
    the sizes, instead of training a policy the Lift env could not feed."""
    import shutil

    import h5py

    _, data = tiny_checkpoint
    bad = shutil.copy(data, tmp_path / "cut.hdf5")
    with h5py.File(bad, "r+") as file:
        for demo in file["data"].values():
            for group in ("obs", "next_obs"):
                if group in demo and "object" in demo[group]:
                    cut = demo[group]["object"][:, :8]
                    del demo[group]["object"]
                    demo[group]["object"] = cut
    with pytest.raises(SystemExit) as exit_info:
        configure(TINY, ["--data", str(bad)])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "--data:" in err and "low-dim observations of 17 features" in err and "lift env observes 19" in err
    wide = shutil.copy(data, tmp_path / "wide.hdf5")  # 8 action values for the 7 of one arm
    with h5py.File(wide, "r+") as file:
        for demo in file["data"].values():
            actions = demo["actions"][()]
            del demo["actions"]
            demo["actions"] = np.concatenate([actions, np.zeros_like(actions[:, :1])], 1)
    with pytest.raises(SystemExit) as exit_info:
        configure(TINY, ["--data", str(wide)])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and "actions of 8 values, but the lift env takes 7" in err


def test_the_checkpoint_carries_the_policy_contract_once(tiny_checkpoint, tmp_path, monkeypatch):
    import dm1.envs.chunking
    from dm1.eval import EvalSetup, evaluate, load_policy

    out, _ = tiny_checkpoint
    extra = load_policy(out / "checkpoint.pt").extra
    spec = extra["policy_spec"]
    assert (spec["task"], spec["method"], spec["chunk_len"], spec["act_steps"], spec["nfe"]) == (
        "lift",
        "mf_disp",
        4,
        None,
        1,
    )
    assert spec["obs_keys"] == ["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"]
    assert "meta" not in extra  # the dataset's description is not stored beside it a second time
    loaded = load_policy(str(out / "checkpoint.pt"))
    # evaluation is built from the spec: the chunk length is not recovered by calling the policy
    monkeypatch.setattr(dm1.envs.chunking, "probe_chunk_len", lambda *a: pytest.fail("probed"))
    result = evaluate(
        loaded.policy, EvalSetup.for_policy(loaded, episodes=1, max_episode_steps=5, act_steps=2)
    )
    assert (result.task, result.method, result.chunk_len, result.act_steps) == ("lift", "mf_disp", 4, 2)
    reordered = replace(loaded, spec=replace(loaded.spec, obs_keys=loaded.spec.obs_keys[::-1]))
    with pytest.raises(ValueError, match=r"reads observation keys \['object', .*but the 'lift' env gives"):
        EvalSetup.for_policy(reordered, episodes=1)


def test_checkpoints_and_results_of_the_former_names_still_load(tiny_checkpoint, tmp_path):
    from dm1.eval import load_policy, read_result

    out, _ = tiny_checkpoint
    path = out / "checkpoint.pt"
    today = load_policy(str(path)).spec

    def former(state):  # the layout written before the spec carried the contract
        spec = state["extra"]["policy_spec"]
        spec["horizon"], spec["steps"] = spec.pop("chunk_len"), spec.pop("nfe")
        for key in ("task", "method", "act_steps", "obs_keys"):
            spec.pop(key)
        state["extra"]["meta"] = {"task": "lift", "obs_keys": list(today.obs_keys)}

    assert load_policy(str(rewritten(path, tmp_path / "former.pt", former))).spec == today
    former_result = {"success_rate": 0.5, "steps": 5, "chunk_horizon": 4, "horizon": 400}
    (tmp_path / "r.json").write_text(json.dumps(former_result))
    today_result = {"success_rate": 0.5, "nfe": 5, "chunk_len": 4, "max_episode_steps": 400}
    assert read_result(tmp_path / "r.json") == today_result


def test_device_option_is_checked_by_the_parser(capsys):
    """--device takes the devices this machine has (default: cuda when available, else cpu)."""
    _, args = configure(TINY, [])
    assert args.device == ("cuda" if torch.cuda.is_available() else "cpu")
    assert configure(TINY, ["--device", "cpu"])[1].device == "cpu"
    for bad, message in [("gpu0", "not a torch device"), ("mps", "not supported")] + (
        [] if torch.cuda.is_available() else [("cuda", "torch.cuda.is_available() is False")]
    ):
        with pytest.raises(SystemExit) as exit_info:
            configure(TINY, ["--device", bad])
        assert exit_info.value.code == 2 and message in capsys.readouterr().err


def test_resume_accepts_a_checkpoint_written_before_a_field_existed(tiny_checkpoint, tmp_path):
    """A checkpoint from before ``vit_stem``/``vit_stride``/``image_backbone`` existed ran with their
    defaults: resuming it with the defaults is the same run, with other values it is refused naming the
    field."""
    from dm1.recipe.resume import check_same_run

    out, _ = tiny_checkpoint

    def before_the_fields(state):
        for entry in (state["extra"]["recipe"], state["extra"]["policy_spec"]):
            entry.pop("vit_stem")
            entry.pop("vit_stride")
            entry.pop("image_backbone")

    (tmp_path / "old").mkdir()
    older = rewritten(out / "checkpoint.pt", tmp_path / "old" / "checkpoint.pt", before_the_fields)
    check_resume(TINY, older.parent)
    extra = load_policy(out / "checkpoint.pt").extra
    check_same_run(older, extra)
    with pytest.raises(RecipeError, match="vit_stride: checkpoint 2, asked 3"):
        check_resume(TINY.with_(vit_stride=3), older.parent)
    with pytest.raises(RecipeError, match="image_backbone: checkpoint 'vit', asked 'cnn'"):
        check_resume(TINY.with_(image_backbone="cnn"), older.parent)


def test_resume_accepts_a_checkpoint_that_stores_fields_under_their_former_names(tiny_checkpoint, tmp_path):
    """Before 2026-12-25 a checkpoint stored the objective as the recipe's ``method`` with its short
    name (``"mf"``), later as ``objective`` with the short name, and the image embedding width as
    ``vit_embed`` (in the recipe and the spec): each resumes as the same run and loads with its
    sampler checked, and another objective is still refused under today's name."""
    from dm1.recipe.resume import check_same_run

    out, _ = tiny_checkpoint

    def oldest_names(state):
        recipe, spec = state["extra"]["recipe"], state["extra"]["policy_spec"]
        recipe.pop("objective")
        recipe["method"] = "mf"
        for entry in (recipe, spec):
            entry["vit_embed"] = entry.pop("image_embed")

    def short_objective(state):
        state["extra"]["recipe"]["objective"] = "mf"

    def short_objective_wrong_sampler(state):
        short_objective(state)
        state["extra"]["policy_spec"]["sampler"] = "euler"

    for name, former in (("oldest", oldest_names), ("short", short_objective)):
        (tmp_path / name).mkdir()
        older = rewritten(out / "checkpoint.pt", tmp_path / name / "checkpoint.pt", former)
        check_resume(TINY, older.parent)
        check_same_run(older, load_policy(out / "checkpoint.pt").extra)
        assert load_policy(older).spec == load_policy(out / "checkpoint.pt").spec
        with pytest.raises(RecipeError, match="objective: checkpoint 'meanflow', asked 'reflow'"):
            check_resume(TINY.with_(objective="reflow", dispersion=None), older.parent)
    wrong = rewritten(out / "checkpoint.pt", tmp_path / "wrong.pt", short_objective_wrong_sampler)
    with pytest.raises(CheckpointError, match="sampler 'euler' is not the one objective 'meanflow' trains"):
        load_policy(wrong)  # the old name is mapped before the sampler check, not skipped


def test_training_threads_default_to_omp_num_threads_or_every_core(monkeypatch):
    from dm1.cli.types import available_cores, default_threads, torch_threads

    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    assert default_threads() == 3
    for unset in ("", "0", "many"):
        monkeypatch.setenv("OMP_NUM_THREADS", unset)
        assert default_threads() == available_cores() >= 1
    before = torch.get_num_threads()
    with torch_threads(1):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == before
    _, args = configure(TINY, ["--threads", "2"])
    assert args.threads == 2
    with pytest.raises(SystemExit):
        configure(TINY, ["--threads", "0"])


def test_recipe_objective_takes_the_dispersion_subsample_and_obs_noise_is_checked():
    from dm1.nn import build_velocity_net
    from dm1.recipe import objective, policy_spec

    recipe = TINY.with_(dispersion_rows=16, embed_activation="silu")
    spec = policy_spec(recipe, {"obs_dim": 10, "action_dim": 7})
    net = build_velocity_net(spec)
    assert objective(recipe, net).dispersions[0].max_rows == 16
    assert isinstance(net.time_embed[2], torch.nn.SiLU) and isinstance(net.cond_embed.mlp[1], torch.nn.SiLU)
    for change in ({"obs_noise": -1.0}, {"dispersion_rows": 1}, {"embed_activation": "relu6"}):
        with pytest.raises(ValueError):
            policy_spec(TINY.with_(**change), {"obs_dim": 10, "action_dim": 7})


def test_a_fresh_run_into_a_finished_one_is_refused_unless_overwrite(tiny_checkpoint, tmp_path, capsys):
    import dm1.recipe

    out, data = tiny_checkpoint
    before = (out / "checkpoint.pt").read_bytes()
    with pytest.raises(SystemExit) as stop:
        dm1.recipe.main(TINY, ["--out", str(out), "--data-dir", str(data.parent)])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and "holds a run's checkpoint" in err and "--overwrite" in err
    assert (out / "checkpoint.pt").read_bytes() == before  # nothing touched
    with pytest.raises(SystemExit) as stop:
        dm1.recipe.main(TINY, ["--resume", "--overwrite", "--out", str(out)])
    assert stop.value.code == 2 and "give one" in capsys.readouterr().err


def test_an_unwritable_out_is_refused_before_any_work(tmp_path, monkeypatch, capsys):
    import dm1.recipe

    monkeypatch.setattr(
        dm1.recipe.runner, "demonstrations", lambda *a: pytest.fail("demonstrations were made")
    )
    blocker = tmp_path / "file"
    blocker.write_text("")  # a file where the run's folder would go
    with pytest.raises(SystemExit) as stop:
        dm1.recipe.main(TINY, ["--out", str(blocker / "run")])
    err = capsys.readouterr().err
    assert stop.value.code == 2 and "cannot write the run there" in err and str(blocker / "run") in err


def test_camera_frames_the_policy_cannot_take_are_refused_by_the_parser(tmp_path, capsys):
    """Image recipe, ``--data``: frames of another size, channels first, float frames or a missing camera
    are each one line naming the member and the shape the policy takes, before any work."""
    import h5py

    from dm1.recipe.presets import preset
    from robomimic_fixture import write_robomimic

    recipe = preset("mf_disp_image", "lift")  # the eye-in-hand camera at 84x84
    key = "robot0_eye_in_hand_image"
    cases = {
        "small": ("frames [N, 32, 32, 3], but the policy takes [N, 84, 84, 3]", None),
        "channels_first": ("must be uint8 [N, H, W, 3]", lambda f: f.transpose(0, 3, 1, 2)),
        "float": (
            f"'data/demo_0/obs/{key}' must be unsigned integer, got dtype float32",
            lambda f: (f / 255).astype(np.float32),
        ),
        "missing": (f"observation key(s) ['{key}'] absent from 'data/demo_0/obs'", "drop"),
    }
    for name, (message, change) in cases.items():
        path = tmp_path / f"{name}.hdf5"
        write_robomimic(path, (3, 2), image_keys=[key], image_hw=(32, 32) if name == "small" else (84, 84))
        if change is not None:
            with h5py.File(path, "r+") as file:
                for demo in file["data"].values():
                    for group in ("obs", "next_obs"):
                        frames = demo[group][key][()]
                        del demo[group][key]
                        if change != "drop":
                            demo[group][key] = change(frames)
        with pytest.raises(SystemExit) as exit_info:
            configure(recipe, ["--data", str(path), "--out", str(tmp_path / name)])
        assert exit_info.value.code == 2, name
        last = capsys.readouterr().err.strip().splitlines()[-1]  # the error: the last line, one line
        assert f"--data: {path}" in last and message in last, (name, last)
        assert not (tmp_path / name).exists()
