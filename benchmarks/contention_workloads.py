"""The evaluation's and the fine-tuning's workloads of ``benchmarks/test_contention.py``: each is run in a
fresh process and prints one JSON line, ``{"steps_per_s": ...}`` (environment control steps per second).

- ``eval``: :func:`dm1.eval.evaluate` of ``zoo/square_mf_disp.pt`` at 1 NFE in ``--workers`` env worker
  processes (one torch thread each, as ``dm1-eval`` runs them), ``--episodes`` episodes of at most
  ``--max-steps`` steps: the result's ``env_steps_per_s`` (every env's steps over the rollout's wall time);
- ``finetune``: :class:`dm1.finetune.Finetuner` on the same policy, ``--workers`` env workers,
  ``--iterations`` iterations of ``--decisions`` decisions (collection, GAE and the PPO update, the learner
  at dm1's default threads): environment steps per second of fine-tuning over the iterations after the
  first (which pays the workers' start-up).

Command: ``python benchmarks/contention_workloads.py eval|finetune [options]``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import dm1  # noqa: F401  (before torch, as in dm1's commands: its OpenMP wait policy must come first)

POLICY = Path(__file__).resolve().parents[1] / "zoo" / "square_mf_disp.pt"


def evaluation_rate(workers: int, episodes: int, max_steps: int) -> float:
    from dm1.eval import EvalSetup, evaluate, load_policy

    loaded = load_policy(POLICY)
    setup = EvalSetup.for_policy(loaded, episodes=episodes, num_envs=workers, max_episode_steps=max_steps)
    return evaluate(loaded.policy, setup).env_steps_per_s


def finetuning_rate(workers: int, iterations: int, decisions: int) -> float:
    from dm1.finetune import FinetuneConfig, Finetuner

    config = FinetuneConfig(
        init=str(POLICY),
        iterations=iterations,
        decisions=decisions,
        num_envs=workers,
        minibatch=decisions // 2,
        critic_warmup=0,
        eval_episodes=0,
    )
    with tempfile.TemporaryDirectory(prefix="dm1-contention-") as out:
        rows = Finetuner(config, out).run(progress=False)
    first, last = rows[0], rows[-1]
    return (last["env_steps"] - first["env_steps"]) / (60 * (last["train_minutes"] - first["train_minutes"]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("workload", choices=("eval", "finetune"))
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--episodes", type=int, default=4, help="eval: episodes")
    parser.add_argument("--max-steps", type=int, default=150, help="eval: episode limit")
    parser.add_argument("--iterations", type=int, default=3, help="finetune: iterations (>= 2)")
    parser.add_argument("--decisions", type=int, default=100, help="finetune: decisions per iteration")
    args = parser.parse_args()
    if args.workload == "eval":
        rate = evaluation_rate(args.workers, args.episodes, args.max_steps)
    else:
        rate = finetuning_rate(args.workers, args.iterations, args.decisions)
    print(json.dumps({"steps_per_s": rate}))


if __name__ == "__main__":
    main()
