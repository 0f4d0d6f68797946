"""Distributed training (torchrun, gloo on CPU): two processes on half batches train exactly as one
process on the whole batch, for ReFlow, MeanFlow (hand-written JVP and the torch.func.jvp fallback)
and MeanFlow with dispersion (regularizer over the global batch)."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from ddp_equivalence import METHODS, train
from dm1.utils.distributed import DistributedContext


def _torchrun(script: str, *args: object, timeout: int) -> subprocess.CompletedProcess:
    """``torchrun --standalone --nproc-per-node 2 tests/<script> args...``, one thread per rank.

    ``--standalone``: torchrun's own rendezvous store binds a free port itself (a port probed here and
    bound later by torchrun could be taken in between). A failed run fails the test with the ranks'
    output; a run still going at ``timeout`` gets SIGABRT, so every rank prints its Python stacks
    (``PYTHONFAULTHANDLER``) into the failure: a hang under load says where it hangs."""
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2"]
    command += [str(Path(__file__).with_name(script)), *map(str, args)]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    env["PYTHONFAULTHANDLER"] = "1"
    process = subprocess.Popen(
        command, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    try:
        out, err = process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGABRT)
        try:
            out, err = process.communicate(timeout=60)
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(process.pid, signal.SIGKILL)
        pytest.fail(f"torchrun {script} still ran after {timeout} s; its processes' stacks:\n{err[-12000:]}")
    if process.returncode != 0:
        pytest.fail(f"torchrun {script} exited {process.returncode}:\n{out[-2000:]}\n{err[-6000:]}")
    return subprocess.CompletedProcess(command, process.returncode, out, err)


@pytest.fixture(scope="module")
def two_process_weights(tmp_path_factory):
    out = tmp_path_factory.mktemp("ddp")
    _torchrun("ddp_equivalence.py", out, timeout=240)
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

    _torchrun("ddp_trainer.py", tmp_path, timeout=240)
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


def test_a_recipe_under_torchrun_trains_on_every_rank_and_rank0_writes(tmp_path):
    """``torchrun --nproc-per-node 2`` on a recipe: rank 0 generates the demonstrations (the other waits),
    both train (global batch = the recipe's) and evaluate (sharded), rank 0 writes one checkpoint of
    world size 2, one log, the evaluation and one table; the checkpoint loads for evaluation like a
    one-process one."""
    import csv

    from dm1.train import load_checkpoint, load_policy

    done = _torchrun("ddp_recipe.py", tmp_path / "run", tmp_path / "data", timeout=400)
    assert done.stdout.count("NFE  success") == 1  # one table: rank 0's
    assert load_checkpoint(tmp_path / "run" / "checkpoint.pt")["world_size"] == 2
    with (tmp_path / "run" / "train_log.csv").open() as handle:
        assert [int(row["step"]) for row in csv.DictReader(handle)] == list(range(1, 21))
    assert (tmp_path / "run" / "eval_nfe1.json").exists()
    assert load_policy(tmp_path / "run" / "checkpoint.pt").spec.task == "lift"


@pytest.fixture(scope="module")
def sharded_evaluation(tmp_path_factory):
    """``tests/ddp_eval.py`` under ``torchrun --nproc-per-node 2``: its per-rank records and output folder."""
    out = tmp_path_factory.mktemp("ddp_eval")
    _torchrun("ddp_eval.py", out, timeout=300)
    return [torch.load(out / f"rank{r}.pt", weights_only=True) for r in range(2)], out


TIMINGS = {"latency_ms", "policy_time_fraction", "env_steps_per_s"}


def _outcome(result: dict) -> dict:
    return {k: v for k, v in result.items() if k not in TIMINGS}


def test_sharded_evaluation_gives_the_one_process_episodes(sharded_evaluation):
    """2 ranks sharing 3 envs (rank 0: envs 0 and 2 in workers, rank 1: env 1 in-process) count the
    episodes of a one-process ``evaluate(num_envs=3)`` with the same seed: same seeds, outcomes, actions
    and observations; every rank returns that result, rank 0 alone writes it and sees every episode."""
    import json

    from ddp_eval import EVALUATION
    from dm1.eval import EvalSetup, evaluate
    from test_eval import ToyModule

    records, out = sharded_evaluation
    seen = []
    one = evaluate(ToyModule(noisy=True), EvalSetup(**EVALUATION), episode_callback=seen.append).to_dict()
    for rank, record in enumerate(records):
        assert _outcome(record["result"]) == _outcome(one), f"rank {rank}"
    assert [(i, k) for i, k, _ in records[0]["episodes"]] == [(e.env_index, e.index) for e in seen]
    assert {e.env_index for e in seen} == {0, 1, 2}
    for (_, _, steps), episode in zip(records[0]["episodes"], seen, strict=True):
        torch.testing.assert_close(steps["action"], episode.trajectory["action"], rtol=0, atol=0)
        torch.testing.assert_close(
            steps["next"]["observation"], episode.trajectory["next", "observation"], rtol=0, atol=0
        )
    first = [e.trajectory["next", "observation"][0] for e in seen]
    assert not torch.equal(first[0], first[-1])  # the envs' scenes differ: the comparison can fail
    assert records[1]["episodes"] == []  # the callback runs on rank 0 only
    assert _outcome(json.loads((out / "api.json").read_text())) == _outcome(one)
    assert list(out.glob(".*tmp")) == []


def test_a_failing_rank_fails_the_sharded_evaluation_on_every_rank(sharded_evaluation):
    records, _ = sharded_evaluation
    for record in records:
        assert "failed on rank 1 of 2 (envs [1], seeds [" in record["error"]
        assert "this policy fails on purpose" in record["error"]


def test_eval_cli_under_torchrun_shares_the_envs(sharded_evaluation):
    """``python -m dm1.eval``'s main on 2 ranks writes one result file (rank 0's), equal to the
    sharded API evaluation above (itself equal to one process), and rank 0's MCAP logs of every episode."""
    import json

    from ddp_eval import EVALUATION

    records, out = sharded_evaluation
    cli = json.loads((out / "cli.json").read_text())
    api = {**records[0]["result"], "method": "noisy"}
    assert _outcome(cli) == _outcome(api)
    assert len(list((out / "cli_mcap").glob("*.mcap"))) == EVALUATION["episodes"]
