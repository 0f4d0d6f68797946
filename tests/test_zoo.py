"""dm1.zoo and inference-only checkpoints: what `zoo/` ships loads and evaluates like a training run."""

from __future__ import annotations

import json

import pytest
import torch
from tensordict import TensorDict

from dm1.data.normalize import MinMaxNormalizer
from dm1.eval import ResultFileError, load_policy
from dm1.losses import MeanFlowLoss
from dm1.nn import PolicySpec, VelocityNetConfig, build_velocity_net
from dm1.train import (
    CheckpointError,
    LogConfig,
    TrainConfig,
    Trainer,
    load_checkpoint,
    save_checkpoint,
)
from dm1.train.inference_checkpoint import POLICY_ENTRIES, save_policy_checkpoint
from dm1.zoo import MANIFEST_NAME, MAX_BYTES, ZooError, add_policy, read_manifest, verify
from dm1.zoo.__main__ import main as zoo_main

SPEC = PolicySpec(
    chunk_len=4,
    action_dim=7,
    obs_dim=19,
    task="lift",
    method="mf_disp",
    net=VelocityNetConfig(width=32, depth=1),
)


def _training_checkpoint(path):
    """What a recipe writes: raw and EMA weights, optimizer, schedule, RNG and the policy's extra state."""
    torch.manual_seed(0)
    normalizer = MinMaxNormalizer(
        {"observation": (-torch.ones(19), torch.ones(19)), "action": (-torch.ones(7), torch.ones(7))}
    )
    extra = {
        "policy_spec": SPEC.to_dict(),
        "normalizer": normalizer.state(),
        "recipe": {"name": "mf_disp", "task": "lift", "train_steps": 3},
        "data": {"file": "x.hdf5"},
        "init_from": None,
    }

    def batch():
        return TensorDict({"observation": torch.randn(8, 1, 19), "action": torch.rand(8, 4, 7) * 2 - 1}, [8])

    trainer = Trainer(
        MeanFlowLoss(build_velocity_net(SPEC)),
        batch,
        TrainConfig(train_steps=3),
        log=LogConfig(log_every=1),
        out_dir=path,
        extra_state=extra,
    )
    trainer.run()
    return trainer.checkpoint_path


def _result(path, nfe, successes, episodes=4, task="lift", act_steps=4):
    path.write_text(
        json.dumps(
            {
                "task": task,
                "nfe": nfe,
                "act_steps": act_steps,
                "episodes": episodes,
                "seed": 7,
                "success_rate": successes / episodes,
                "success_ci95": [0.1, 0.9],
                "episode_success": [True] * successes + [False] * (episodes - successes),
            }
        )
    )
    return path


def test_policy_checkpoint_keeps_the_policy_and_nothing_to_train_with(tmp_path):
    source = _training_checkpoint(tmp_path / "run")
    target = save_policy_checkpoint(source, tmp_path / "p.pt", info={"name": "p"})
    state = torch.load(target, weights_only=True)  # plain weights_only load
    assert {"optimizer", "scheduler", "rng", "model"}.isdisjoint(state)
    assert set(load_checkpoint(target)["extra"]) == set(POLICY_ENTRIES)
    assert target.stat().st_size < source.stat().st_size / 2
    a, b = load_policy(source), load_policy(str(target))
    assert b.spec == a.spec
    obs, noise = torch.randn(5, 1, 19), torch.randn(5, 4, 7)
    torch.testing.assert_close(
        b.policy.sample(obs, noise=noise), a.policy.sample(obs, noise=noise), rtol=0, atol=0
    )
    with pytest.raises(CheckpointError, match="lacks"):
        load_policy(target, use_ema=False)  # the raw weights are not shipped
    trainer = Trainer(MeanFlowLoss(build_velocity_net(SPEC)), lambda: None, TrainConfig(train_steps=3))
    with pytest.raises(CheckpointError, match="lacks"):
        trainer.load(target)  # nor is anything a resume needs


def test_add_writes_the_entry_and_its_manifest_row_and_check_finds_tampering(tmp_path, capsys):
    source = _training_checkpoint(tmp_path / "run")
    results = [_result(tmp_path / "e1.json", 1, 3), _result(tmp_path / "e5.json", 5, 4)]
    zoo = tmp_path / "zoo"
    row = add_policy(
        zoo,
        "lift_tiny",
        source,
        command="python recipes/x.py",
        commit="abc1234",
        results=results,
        machine="test",
    )
    assert read_manifest(zoo) == [row]
    assert row["file"] == "lift_tiny.pt" and row["bytes"] <= MAX_BYTES and row["task"] == "lift"
    assert [(e["nfe"], e["successes"], e["episodes"]) for e in row["results"]] == [(1, 3, 4), (5, 4, 4)]
    assert row["training_minutes"] is not None and row["train_steps"] == 3
    assert "lift_tiny.pt | lift | mf_disp | 1 | 4 | 0.75 (3/4)" in (zoo / "README.md").read_text()
    assert row["act_steps"] == 4  # the spec's None: the whole chunk
    assert verify(zoo) == [] and zoo_main(["--zoo", str(zoo), "check"]) == 0
    # the same name again replaces its row
    add_policy(
        zoo, "lift_tiny", source, command="again", commit="abc1234", results=results[:1], machine="test"
    )
    assert [r["command"] for r in read_manifest(zoo)] == ["again"]
    blob = bytearray((zoo / "lift_tiny.pt").read_bytes())
    blob[-100] ^= 0xFF
    (zoo / "lift_tiny.pt").write_bytes(bytes(blob))
    (zoo / "stray.pt").write_bytes(b"x")
    problems = verify(zoo)
    assert any("sha256 differs" in p for p in problems) and any(
        "stray.pt: not in the manifest" in p for p in problems
    )
    assert zoo_main(["--zoo", str(zoo), "check"]) == 1
    assert "problem(s)" in capsys.readouterr().out


def test_add_can_publish_the_entry_with_its_recipes_act_steps(tmp_path):
    source = _training_checkpoint(tmp_path / "run")
    kw = {"command": "c", "commit": "abc1234", "machine": "test"}
    results = [_result(tmp_path / "e.json", 1, 3, act_steps=2)]
    row = add_policy(tmp_path / "zoo", "p", source, results=results, act_steps=2, **kw)
    assert row["act_steps"] == 2 and row["results"][0]["act_steps"] == 2
    assert load_policy(tmp_path / "zoo" / "p.pt").spec.act_steps == 2
    with pytest.raises(ValueError, match=r"act_steps must be in \[1, chunk_len=4\], got 5"):
        add_policy(tmp_path / "zoo", "q", source, results=results, act_steps=5, **kw)


def test_add_refuses_what_would_mislead(tmp_path, capsys):
    source = _training_checkpoint(tmp_path / "run")
    zoo = tmp_path / "zoo"
    kw = {"command": "c", "commit": "x", "machine": "m"}
    with pytest.raises(ZooError, match="trained on 'lift'"):
        add_policy(zoo, "p", source, results=[_result(tmp_path / "s.json", 1, 1, task="square")], **kw)
    with pytest.raises(ZooError, match="plain file stem"):
        add_policy(zoo, "../p", source, results=[_result(tmp_path / "e.json", 1, 1)], **kw)
    state = load_checkpoint(source)
    state["ema"] = {k: v.new_full(v.shape, float("nan")) for k, v in state["ema"].items()}
    save_checkpoint({k: v for k, v in state.items() if k != "format"}, tmp_path / "nan.pt")
    with pytest.raises(CheckpointError, match="non-finite"):
        add_policy(zoo, "p", tmp_path / "nan.pt", results=[_result(tmp_path / "e.json", 1, 1)], **kw)
    (tmp_path / "notes.json").write_text("success: 9/10")
    with pytest.raises(ResultFileError, match=r"notes\.json: not a dm1 evaluation result"):
        add_policy(zoo, "p", source, results=[tmp_path / "notes.json"], **kw)
    assert not (zoo / MANIFEST_NAME).exists() and not list(zoo.glob("*.pt"))
    add = ["--zoo", str(zoo), "add", "p", "--command", "c", "--commit", "x"]
    for checkpoint, results, message in (
        (tmp_path / "missing.pt", tmp_path / "e.json", "missing.pt"),
        (source, tmp_path / "notes.json", "notes.json: not a dm1 evaluation result"),
        (source, tmp_path / "s.json", "trained on 'lift'"),
    ):
        with pytest.raises(SystemExit) as stop:
            zoo_main([*add, "--checkpoint", str(checkpoint), "--results", str(results)])
        err = capsys.readouterr().err
        assert stop.value.code == 2 and err.startswith("dm1-zoo: error: ") and message in err
        assert len(err.splitlines()) == 1


def test_the_committed_zoo_verifies_and_its_policies_act():
    """``zoo/`` of this checkout (low-dim and image policies): every row matches its file, was evaluated
    on at least 50 episodes (a one-step policy at 1 NFE; ReFlow, an Euler policy, and Diffusion Policy, a
    DDPM one, at their own NFE), and maps
    a normalised observation (and camera images, for an image policy) to a finite chunk of its spec's shape."""
    from pathlib import Path

    zoo = Path(__file__).resolve().parents[1] / "zoo"
    rows = read_manifest(zoo)
    assert rows, f"{zoo}: no manifest rows"
    assert verify(zoo) == []
    for row in rows:
        one_step = row["sampler"] in ("meanflow", "shortcut")
        assert any((e["nfe"] == 1 or not one_step) and e["episodes"] >= 50 for e in row["results"]), row[
            "name"
        ]
        loaded = load_policy(zoo / row["file"])
        spec = loaded.spec
        size = (1, spec.obs_horizon, 3, spec.image_size, spec.image_size)
        images = {f"{camera}_image": torch.full(size, 128, dtype=torch.uint8) for camera in spec.cameras}
        obs = TensorDict({"observation": torch.zeros(1, spec.obs_horizon, spec.obs_dim), **images}, [1])
        action = loaded.policy(obs)["action"]
        assert action.shape == (1, spec.chunk_len, spec.action_dim) and torch.isfinite(action).all()
