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
