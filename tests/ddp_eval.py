"""Test script for ``torchrun``: one evaluation sharded over the ranks, through the API and the CLI.

``torchrun --nproc-per-node N tests/ddp_eval.py OUT_DIR`` writes ``OUT_DIR/rank<r>.pt`` on every rank:
the result of :data:`EVALUATION` (``"result"``), the ``(env_index, index, steps)`` of the episodes
its callback saw (rank 0's callback; ``"episodes"``), and the message of the error that a failing rank
caused (``"error"``). Then ``python -m dm1.eval``'s ``main`` runs the same evaluation and writes
``OUT_DIR/cli.json`` and MCAP logs. ``tests/test_distributed.py`` compares the API's result with one
process, and the CLI's with the API's.
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch

from dm1.eval import EvalSetup, evaluate
from dm1.eval.cli import main as cli_main
from dm1.eval.sharding import ShardedEvaluationError
from dm1.utils.distributed import DistributedContext
from test_eval import ToyModule

EVALUATION = dict(task="lift", episodes=4, num_envs=3, seed=2, max_episode_steps=6, act_steps=2)
"""Envs 0 and 2 go to rank 0 (worker processes), env 1 to rank 1 (in-process)."""
FAILING = {**EVALUATION, "episodes": 2, "num_envs": 2}
"""One env per rank, in-process; rank 1's policy raises."""


class FailingModule(ToyModule):
    def forward(self, tensordict, *args, **kwargs):
        raise RuntimeError("this policy fails on purpose")


def main(out: Path) -> None:
    context = DistributedContext.from_env(backend="gloo")
    seen = []
    result = evaluate(
        ToyModule(noisy=True),
        EvalSetup(**EVALUATION),
        out=str(out / "api.json"),
        episode_callback=seen.append if context.is_main else None,
        distributed=context,
    )
    try:
        evaluate(
            FailingModule() if context.rank == 1 else ToyModule(), EvalSetup(**FAILING), distributed=context
        )
        error = ""
    except ShardedEvaluationError as err:
        error = str(err)
    record = {
        "result": result.to_dict(),
        "episodes": [
            (e.env_index, e.index, e.trajectory.select("action", ("next", "observation")).to_dict())
            for e in seen
        ],
        "error": error,
    }
    torch.save(record, out / f"rank{context.rank}.pt")
    cli_main(
        [
            "--policy",
            "test_eval:noisy_lift_factory",
            "--episodes",
            str(EVALUATION["episodes"]),
            "--num-envs",
            str(EVALUATION["num_envs"]),
            "--seed",
            str(EVALUATION["seed"]),
            "--max-episode-steps",
            str(EVALUATION["max_episode_steps"]),
            "--out",
            str(out / "cli.json"),
            "--mcap",
            str(EVALUATION["episodes"]),
            "--quiet",
        ]
    )  # leaves the process group


if __name__ == "__main__":
    main(Path(sys.argv[1]))
