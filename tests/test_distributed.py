"""Distributed training (torchrun, gloo on CPU): two processes on half batches train exactly as one
process on the whole batch, for ReFlow, MeanFlow (hand-written JVP and the torch.func.jvp fallback)
and MeanFlow with dispersion (regularizer over the global batch)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from ddp_equivalence import METHODS, train
from dm1.train.distributed import DistributedContext


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture(scope="module")
def two_process_weights(tmp_path_factory):
    out = tmp_path_factory.mktemp("ddp")
    script = Path(__file__).with_name("ddp_equivalence.py")
    command = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2"]
    command += ["--master-addr", "127.0.0.1", "--master-port", str(_free_port()), str(script), str(out)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    subprocess.run(command, check=True, env=env, timeout=240, capture_output=True)
    return {method: torch.load(out / f"{method}.pt", weights_only=True) for method in METHODS}


@pytest.mark.parametrize("method", METHODS)
def test_two_processes_on_half_batches_equal_one_on_the_whole(method, two_process_weights):
    one = train(method, DistributedContext())
    two = two_process_weights[method]
    assert one.keys() == two.keys()
    for key, value in one.items():
        torch.testing.assert_close(two[key], value, rtol=1e-4, atol=1e-5, msg=f"{method}: {key}")


def test_shards_cover_the_batch_once():
    shards = [DistributedContext(rank=r, world_size=4).shard(12) for r in range(4)]
    assert [list(range(12))[s] for s in shards] == [[0, 1, 2], [3, 4, 5], [6, 7, 8], [9, 10, 11]]
    with pytest.raises(ValueError, match="not divisible by 4 processes"):
        DistributedContext(rank=0, world_size=4).shard(10)


def test_trainer_with_two_processes_resumes_exactly_and_rank0_writes(tmp_path):
    """Trainer under torchrun: a run stopped after step 15 and resumed from its step-10 checkpoint ends on
    the uninterrupted run's weights (every rank restores its own RNG states); one log, written by rank 0,
    with each step once; a one-process resume of the two-process checkpoint is refused."""
    import csv

    from ddp_trainer import run
    from dm1.train import CheckpointError, load_checkpoint

    script = Path(__file__).with_name("ddp_trainer.py")
    command = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2"]
    command += ["--master-addr", "127.0.0.1", "--master-port", str(_free_port()), str(script), str(tmp_path)]
    subprocess.run(
        command, check=True, env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=240, capture_output=True
    )
    straight = torch.load(tmp_path / "straight.pt", weights_only=True)
    resumed = torch.load(tmp_path / "killed.pt", weights_only=True)
    for key, value in straight.items():
        torch.testing.assert_close(resumed[key], value, rtol=0, atol=0, msg=key)
    with (tmp_path / "killed" / "train_log.csv").open() as handle:
        assert [int(row["step"]) for row in csv.DictReader(handle)] == list(range(1, 21))
    state = load_checkpoint(tmp_path / "killed" / "checkpoint.pt")
    assert state["world_size"] == 2 and len(state["rng_ranks"]) == 2
    with pytest.raises(CheckpointError, match="trained by 2 process"):
        run(tmp_path / "killed", DistributedContext(), resume=True)


def test_a_recipe_under_torchrun_trains_on_every_rank_and_evaluates_on_rank0(tmp_path):
    """``torchrun --nproc-per-node 2`` on a recipe: rank 0 generates the demonstrations (the other waits),
    both train (global batch = the recipe's), rank 0 writes one checkpoint of world size 2 and one log,
    and evaluates; the checkpoint loads for evaluation like a one-process one."""
    import csv

    from dm1.train import load_checkpoint, load_trained_policy

    script = Path(__file__).with_name("ddp_recipe.py")
    command = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2"]
    command += ["--master-addr", "127.0.0.1", "--master-port", str(_free_port()), str(script)]
    command += [str(tmp_path / "run"), str(tmp_path / "data")]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    done = subprocess.run(command, check=True, env=env, timeout=400, capture_output=True, text=True)
    assert done.stdout.count("NFE  success") == 1  # one table: rank 0's
    assert load_checkpoint(tmp_path / "run" / "checkpoint.pt")["world_size"] == 2
    with (tmp_path / "run" / "train_log.csv").open() as handle:
        assert [int(row["step"]) for row in csv.DictReader(handle)] == list(range(1, 21))
    assert (tmp_path / "run" / "eval_nfe1.json").exists()
    assert load_trained_policy(tmp_path / "run" / "checkpoint.pt").spec.task == "lift"
