"""Mutation trial of checkpoints (issue 10): every mutant is refused with a CheckpointError naming the file,
or loads exactly what was saved. Never a raw traceback, never a silently different model.

Two generators, both seeded: single-bit flips at random byte offsets of a small trained checkpoint, and
structural mutants of its entries (deleted keys, wrong types, out-of-range steps, non-finite weights,
broken spec, normaliser, optimizer, scheduler or RNG state), written with a valid content hash so that
they reach the semantic checks. Each mutant goes through both loaders: ``Trainer.load`` (resume) and
``load_policy`` (evaluation).
"""

from __future__ import annotations

import copy
import random
import re

import pytest
import torch

from dm1.nn import build_velocity_net
from dm1.recipe import Recipe, load_dataset, objective, policy_spec, train_policy
from dm1.train import CheckpointError, Trainer, load_checkpoint, load_policy, save_checkpoint
from fuzz_scale import fuzz_scale
from robomimic_fixture import write_robomimic

BIT_FLIPS = 250 * fuzz_scale()

RECIPE = Recipe(name="mf", task="lift").with_(
    demos=3,
    train_steps=6,
    batch_size=8,
    width=16,
    depth=1,
    time_dim=8,
    time_hidden=8,
    cond_hidden=8,
    nfe=(1,),
    eval_episodes=1,
    num_envs=1,
)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("fuzz")
    write_robomimic(root / "lift.hdf5", lengths=(6, 5, 7))
    dataset = load_dataset(RECIPE, root / "lift.hdf5")
    train_policy(RECIPE, dataset, root / "run", progress=False)
    return root / "run" / "checkpoint.pt", dataset


def _fresh_trainer(dataset):
    net = build_velocity_net(policy_spec(RECIPE, dataset.meta))
    return Trainer(objective(RECIPE, net), None, RECIPE.training)


def _outcome(path, dataset):
    """For each loader: ``"refused"`` (CheckpointError naming ``path``) or the loaded weights."""
    results = []
    for load in (lambda: _fresh_trainer(dataset).load(path), lambda: load_policy(path)):
        try:
            loaded = load()
        except CheckpointError as err:
            assert str(path) in str(err), err
            results.append("refused")
            continue
        results.append(loaded)
    return results


def _same_as_saved(outcomes, reference):
    trainer_ok, policy = outcomes
    if policy != "refused":
        for name, value in policy.policy.state_dict().items():
            assert torch.equal(value, reference[name]), f"{name} differs from the saved weights"
    return trainer_ok, policy


def test_bit_flips_are_refused_or_harmless(trained, tmp_path):
    path, dataset = trained
    reference = load_policy(path).policy.state_dict()
    data = path.read_bytes()
    rng = random.Random(0)
    refused = 0
    for _ in range(BIT_FLIPS):
        mutant = bytearray(data)
        mutant[rng.randrange(len(mutant))] ^= 1 << rng.randrange(8)
        target = tmp_path / "flipped.pt"
        target.write_bytes(bytes(mutant))
        outcomes = _same_as_saved(_outcome(target, dataset), reference)
        refused += "refused" in outcomes
    # measured: 201 of 250 refused, the other 49 (zip metadata torch does not read) load identically
    assert refused >= BIT_FLIPS // 2


def _structural_mutants(state):
    ema_key = next(iter(state["ema"]))
    yield "no step", lambda s: s.pop("step")
    for step in (-5, 10**12, "7", None, 3.5):
        yield f"step {step!r}", lambda s, v=step: s.update(step=v)
    yield "no ema", lambda s: s.update(ema=None)
    yield "ema not a dict", lambda s: s.update(ema=[1, 2])
    yield "nan ema", lambda s: s["ema"][ema_key].fill_(float("nan"))
    yield "inf model", lambda s: next(iter(s["model"].values())).fill_(float("inf"))
    yield "ema of another shape", lambda s: s["ema"].update({ema_key: torch.zeros(3)})
    yield "no normalizer", lambda s: s["extra"].update(normalizer=None)
    yield "normalizer garbage", lambda s: s["extra"].update(normalizer={"keys": ["x"]})
    yield "normalizer of another size", lambda s: s["extra"]["normalizer"]["low"][0].resize_(3)
    yield "no policy_spec", lambda s: s["extra"].pop("policy_spec")
    yield "spec width str", lambda s: s["extra"]["policy_spec"].update(width="wide")
    yield "spec unknown field", lambda s: s["extra"]["policy_spec"].update(colour="red")
    yield "spec other width", lambda s: s["extra"]["policy_spec"].update(width=24)
    yield "extra not a dict", lambda s: s.update(extra=[])
    yield "optimizer garbage", lambda s: s.update(optimizer={"state": 3})
    yield "scheduler garbage", lambda s: s.update(scheduler=None)
    yield "rng torch garbage", lambda s: s["rng"].update(torch=torch.zeros(2))
    yield "rng missing", lambda s: s.update(rng={})
    yield "ema_updates str", lambda s: s.update(ema_updates="many")


def test_structural_mutants_are_refused(trained, tmp_path):
    path, dataset = trained
    state = load_checkpoint(path)
    state.pop("format")
    for name, change in _structural_mutants(state):
        mutant = copy.deepcopy(state)
        change(mutant)
        target = tmp_path / "mutant.pt"
        save_checkpoint(mutant, target)
        outcomes = _outcome(target, dataset)
        assert "refused" in outcomes, f"mutant {name!r} was accepted by both loaders"


def _weight_mutants(state):
    """(name, change, message, refused by load_policy too): weights no trained network holds."""
    ema_key = next(k for k, v in state["ema"].items() if v.is_floating_point())
    model_key = next(k for k, v in state["model"].items() if v.is_floating_point())
    first_param = next(iter(state["optimizer"]["state"]))
    yield "ema int64", lambda s: s["ema"].update({ema_key: s["ema"][ema_key].long()}), "is torch.int64", True
    yield "ema 1e30", lambda s: s["ema"][ema_key].fill_(1e30), "holds values up to 1e+30", True
    yield "model 1e30", lambda s: s["model"][model_key].fill_(-1e30), "holds values up to 1e+30", False
    yield (
        "nan optimizer moment",
        lambda s: s["optimizer"]["state"][first_param]["exp_avg"].fill_(float("nan")),
        f"optimizer state 'exp_avg' of parameter {first_param} has non-finite values",
        False,
    )


def test_weights_no_trained_network_holds_are_refused_by_resume_and_by_the_policy_loader(trained, tmp_path):
    path, dataset = trained
    state = load_checkpoint(path)
    state.pop("format")
    for name, change, message, policy_refuses in _weight_mutants(state):
        mutant = copy.deepcopy(state)
        change(mutant)
        target = tmp_path / f"{name.replace(' ', '_')}.pt"
        save_checkpoint(mutant, target)
        with pytest.raises(CheckpointError, match=re.escape(message)) as refused:
            _fresh_trainer(dataset).load(target)
        assert str(target) in str(refused.value), name
        if policy_refuses:
            with pytest.raises(CheckpointError, match=re.escape(message)):
                load_policy(target)
