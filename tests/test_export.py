"""dm1.deploy: the deployed policy as a torch.export program, runnable with plain torch."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest
import torch
from tensordict import TensorDict

from dm1.data.normalize import MinMaxNormalizer
from dm1.deploy.export import (
    DeployablePolicy,
    compile_program,
    example_inputs,
    export_policy,
    main,
    read_io,
    save_program,
)
from dm1.nn import PolicySpec, VelocityNetConfig, build_policy
from dm1.train.checkpoint import save_checkpoint

SETUPS = {
    "low_dim": {"obs_dim": 19},
    "image": {
        "obs_dim": 9,
        "cameras": ("robot0_eye_in_hand",),
        "image_size": 16,
        "net": VelocityNetConfig(image_embed=32, vit_depth=1, vit_heads=2, shift_pad=2),
    },
    "image_cnn": {  # the image recipes' backbone: PixelConv2d, channels-last convolutions
        "obs_dim": 9,
        "cameras": ("agentview", "robot0_eye_in_hand"),
        "image_size": 36,
        "net": VelocityNetConfig(image_backbone="cnn", image_embed=16, shift_pad=2),
    },
}


def _policy(setup: str, nfe: int = 1):
    torch.manual_seed(0)
    spec = PolicySpec(chunk_len=4, action_dim=7, nfe=nfe, task="lift", method="mf", **SETUPS[setup])
    policy = build_policy(spec).eval()
    low = -torch.rand(spec.obs_dim) * 4 - 1
    low[3] = 0.5  # a constant feature: normalises to 0
    high = torch.rand(spec.obs_dim) * 4 + 1
    high[3] = 0.5
    normalizer = MinMaxNormalizer({"observation": (low, high), "action": (-torch.ones(7) * 2, torch.ones(7))})
    return policy, normalizer, spec


def _eager(policy, normalizer, observation, noise):
    """The TensorDict policy on normalised observations, de-normalised: what evaluation runs."""
    td = normalizer.normalize(TensorDict(dict(observation), [noise.shape[0]]), ["observation"])
    td.set("action", policy.sample(*(td[k] for k in policy.in_keys), noise=noise))
    return normalizer.denormalize(td, ["action"])["action"]


@pytest.mark.parametrize("setup", list(SETUPS))
@pytest.mark.parametrize("nfe", [1, 3])
def test_deployable_policy_equals_the_eager_policy(setup, nfe):
    policy, normalizer, spec = _policy(setup, nfe)
    deployable = DeployablePolicy(policy, normalizer)
    for seed in range(3):
        observation, noise = example_inputs(policy, spec, batch=3, seed=seed)
        torch.testing.assert_close(
            deployable(observation, noise), _eager(policy, normalizer, observation, noise), atol=1e-5, rtol=0
        )


def test_normalizer_affine_form_matches_the_map():
    _, normalizer, _ = _policy("low_dim")
    x = torch.randn(5, 1, 19) * 3
    scale, offset = normalizer.affine("observation")
    torch.testing.assert_close(x * scale + offset, normalizer.normalize_tensor("observation", x))
    a = torch.rand(5, 4, 7) * 2 - 1
    scale, offset = normalizer.affine("action", inverse=True)
    torch.testing.assert_close(a * scale + offset, normalizer.denormalize_tensor("action", a))


_PLAIN_TORCH_RUNNER = textwrap.dedent(
    """
    import importlib.abc, sys

    class NoDm1(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name == "dm1" or name.startswith("dm1."):
                raise ImportError("dm1 is off the path in this test")
            return None

    sys.meta_path.insert(0, NoDm1())
    import torch

    program_path, cases_path, out_path = sys.argv[1:4]
    program = torch.export.load(program_path)
    (example_obs, example_noise), _ = program.example_inputs
    module = program.module()
    cases = torch.load(cases_path, weights_only=True)
    outputs = [module(observation, noise) for observation, noise in cases]
    outputs.append(module(example_obs, example_noise))
    assert not any(m == "dm1" or m.startswith("dm1.") for m in sys.modules)
    torch.save(outputs, out_path)
    """
)


@pytest.mark.parametrize("setup", list(SETUPS))
def test_exported_program_runs_with_plain_torch_and_equals_eager(setup, tmp_path):
    policy, normalizer, spec = _policy(setup)
    program = export_policy(policy, normalizer, spec)
    path = save_program(program, spec, tmp_path / "policy.pt2")
    assert [p.name for p in tmp_path.iterdir()] == ["policy.pt2"]  # nothing half-written beside it
    cases = [example_inputs(policy, spec, batch=b, seed=10 + b) for b in (1, 5)]
    torch.save(cases, tmp_path / "cases.pt")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    subprocess.run(
        [
            sys.executable,
            "-c",
            _PLAIN_TORCH_RUNNER,
            str(path),
            str(tmp_path / "cases.pt"),
            str(tmp_path / "out.pt"),
        ],
        check=True,
        env=env,
        cwd=tmp_path,
        timeout=300,
    )
    outputs = torch.load(tmp_path / "out.pt", weights_only=True)
    for (observation, noise), out in zip(cases, outputs, strict=False):
        torch.testing.assert_close(out, _eager(policy, normalizer, observation, noise), atol=1e-5, rtol=0)
    io = read_io(path)
    assert [entry["name"] for entry in io["inputs"]] == [*policy.in_keys, "noise"]
    assert io["inputs"][-1]["shape"] == ["B", 4, 7] and io["output"]["shape"] == ["B", 4, 7]
    assert io["spec"]["task"] == "lift"


def test_export_command_line(tmp_path, capsys):
    policy, normalizer, spec = _policy("low_dim")
    weights = policy.velocity_net.state_dict()
    extra = {"policy_spec": spec.to_dict(), "normalizer": normalizer.state()}
    checkpoint = save_checkpoint(
        {"model": weights, "ema": weights, "extra": extra}, tmp_path / "checkpoint.pt"
    )
    assert main(["--checkpoint", str(checkpoint), "--out", str(tmp_path / "p.pt2"), "--nfe", "2"]) == 0
    printed = capsys.readouterr().out
    assert "2 NFE" in printed and "max |exported - eager|" in printed
    assert json.loads(json.dumps(read_io(tmp_path / "p.pt2")))["spec"]["method"] == "mf"
    with pytest.raises(SystemExit) as exit_info:
        main(["--checkpoint", str(tmp_path / "missing.pt"), "--out", str(tmp_path / "q.pt2")])
    assert exit_info.value.code == 2
    assert "missing.pt: no such checkpoint file" in capsys.readouterr().err
    assert not (tmp_path / "q.pt2").exists()
    with pytest.raises(SystemExit) as exit_info:
        main(["--checkpoint", str(checkpoint), "--out", str(tmp_path / "r.pt2"), "--nfe", "0"])
    assert exit_info.value.code == 2


def test_the_documented_io_description_and_robot_loop_run(tmp_path, monkeypatch):
    """docs/deploy.md's robot loop, run against a freshly exported program."""
    import re
    from pathlib import Path

    policy, normalizer, spec = _policy("low_dim")
    save_program(export_policy(policy, normalizer, spec), spec, tmp_path / "policy.pt2")
    text = (Path(__file__).parents[1] / "docs" / "deploy.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    described, loop = (next(b for b in blocks if mark in b) for mark in ("extra_files=extra", "def plan"))
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    for block in (described, loop):
        exec(compile(block, "docs/deploy.md", "exec"), namespace)
    assert namespace["io"]["execution"] == {"chunk_len": 4, "act_steps": spec.act_steps or 4}
    assert namespace["chunk"].shape == (4, 7) and namespace["action"].shape == (7,)


_PLAIN_TORCH_AOTI_RUNNER = _PLAIN_TORCH_RUNNER.replace(
    "program = torch.export.load(program_path)\n(example_obs, example_noise), _ = program.example_inputs\n"
    "module = program.module()",
    "module = torch._inductor.aoti_load_package(program_path)\nexample_obs, example_noise = torch.load("
    "cases_path, weights_only=True)[0]",
)


def test_aoti_package_runs_with_plain_torch_and_equals_eager(tmp_path):
    """The ahead-of-time compiled form (AOTInductor) of the low-dim program: loaded without dm1, equal
    to the eager policy to 1e-5, for batch sizes other than the example's (dynamic batch)."""
    assert "aoti_load_package" in _PLAIN_TORCH_AOTI_RUNNER
    policy, normalizer, spec = _policy("low_dim")
    path = compile_program(export_policy(policy, normalizer, spec), tmp_path / "policy_aoti.pt2")
    assert [p.name for p in tmp_path.iterdir()] == ["policy_aoti.pt2"]
    cases = [example_inputs(policy, spec, batch=b, seed=20 + b) for b in (1, 3)]
    torch.save(cases, tmp_path / "cases.pt")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    runner = [sys.executable, "-c", _PLAIN_TORCH_AOTI_RUNNER, str(path), str(tmp_path / "cases.pt")]
    subprocess.run([*runner, str(tmp_path / "out.pt")], check=True, env=env, cwd=tmp_path, timeout=300)
    outputs = torch.load(tmp_path / "out.pt", weights_only=True)
    for (observation, noise), out in zip(cases, outputs, strict=False):
        torch.testing.assert_close(out, _eager(policy, normalizer, observation, noise), atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match=r"must end in \.pt2"):
        compile_program(export_policy(policy, normalizer, spec), tmp_path / "policy.so")


def test_an_export_whose_actions_are_not_finite_is_refused_and_writes_nothing(tmp_path, capsys):
    """EMA weights of 1e5 are finite and within the loaders' bound (``MAX_ABS_WEIGHT``), but the
    policy's actions are not: the export check must fail (``max(0.0, nan)`` is 0.0, which once printed a
    difference of 0 for an all-NaN program)."""
    from pathlib import Path

    from checkpoint_mutation import rewritten
    from dm1.deploy.export import main as export_main
    from dm1.train.checkpoint import MAX_ABS_WEIGHT

    def absurd(state):
        big = MAX_ABS_WEIGHT / 10
        state["ema"] = {k: v.fill_(big) if v.is_floating_point() else v for k, v in state["ema"].items()}

    zoo = Path(__file__).resolve().parents[1] / "zoo" / "square_mf.pt"
    checkpoint = rewritten(zoo, tmp_path / "absurd.pt", absurd)
    with pytest.raises(SystemExit) as stop:
        export_main(["--checkpoint", str(checkpoint), "--out", str(tmp_path / "p.pt2"), "--check", "1"])
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert stop.value.code == 2 and err.startswith("dm1-export: error: ") and "non-finite actions" in err
    assert not (tmp_path / "p.pt2").exists()


def test_a_checkpoint_whose_normaliser_is_constant_is_refused_by_eval_and_export(tmp_path, capsys):
    """A normaliser with high == low everywhere (damaged statistics, content hash recomputed) would map
    every action to one point: dm1-eval and dm1-export refuse it in one line, exit 2."""
    from pathlib import Path

    from checkpoint_mutation import rewritten
    from dm1.deploy.export import main as export_main
    from dm1.eval.cli import main as eval_main

    def flatten(state):
        stats = state["extra"]["normalizer"]  # {"keys", "eps", "low": [per key], "high": [per key]}
        stats["high"] = [low.clone() for low in stats["low"]]

    zoo = Path(__file__).resolve().parents[1] / "zoo" / "square_mf.pt"
    checkpoint = rewritten(zoo, tmp_path / "flat.pt", flatten)
    for command, args in (
        (export_main, ["--out", str(tmp_path / "p.pt2")]),
        (eval_main, ["--episodes", "1", "--out", str(tmp_path / "r.json")]),
    ):
        with pytest.raises(SystemExit) as stop:
            command(["--checkpoint", str(checkpoint), *args])
        err = capsys.readouterr().err.strip().splitlines()[-1]
        assert stop.value.code == 2 and "every feature is constant" in err and str(checkpoint) in err
