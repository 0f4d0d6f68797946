"""Square at the paper's scale on one GPU, then 50 evaluation episodes on CPU workers (issue 20).

Training: the ``mf_disp`` Square recipe (its defaults: network, chunking, schedule) for ``--epochs``
passes over the demonstrations (DM1 trains 2000 epochs at batch 256) at ``--batch-size``, on
``--device`` (the demonstrations' tensors live there and batches are gathered there: no host round
trip per step, ``docs/scale.md``). Evaluation: the EMA policy at 1 NFE over ``--episodes`` episodes in
``--eval-workers`` env worker processes on the CPU. The JSON (``--out``) records the device's name,
the step count, training and evaluation wall times, steps/s and the success rate with its 95%
interval, and whether it all fit ``--budget-min``.

On a GPU machine with 16 cores::

    python benchmarks/gpu_square.py --device cuda --eval-workers 16 --out benchmarks/out/gpu_square.json

``tests/test_gpu_square.py`` runs it tiny on the CPU (``make test``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import torch

from dm1.recipe import runner
from dm1.recipe.presets import preset
from dm1.utils.atomic import atomic_path


def device_label(device: str) -> str:
    """The device's name as the results table gives it (``torch.cuda.get_device_name``, or ``cpu``)."""
    return torch.cuda.get_device_name(device) if torch.device(device).type == "cuda" else "cpu"


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cuda")
    p.add_argument(
        "--data", default=None, help="Square demonstrations (default: the recipe's, generated if missing)"
    )
    p.add_argument("--data-dir", default="data")
    p.add_argument("--epochs", type=float, default=2000.0, help="passes over the demonstrations (DM1: 2000)")
    p.add_argument("--batch-size", type=int, default=None, help="default: the recipe's")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--eval-workers", type=int, default=16)
    p.add_argument("--max-episode-steps", type=int, default=None, help="default: the task's")
    p.add_argument("--budget-min", type=float, default=10.0)
    p.add_argument("--out", default="benchmarks/out/gpu_square.json")
    p.add_argument("--run-dir", default="runs/gpu_square")
    args = p.parse_args(argv)
    recipe = preset("mf_disp", "square")
    if args.batch_size is not None:
        recipe = recipe.with_(batch_size=args.batch_size)
    data = Path(args.data) if args.data else runner.demonstrations(recipe, Path(args.data_dir))
    dataset = runner.load_dataset(recipe, data)
    steps = max(1, math.ceil(args.epochs * len(dataset) / recipe.training.batch_size))
    recipe = recipe.with_(train_steps=steps, num_envs=args.eval_workers, eval_episodes=args.episodes)
    tic = time.perf_counter()
    trainer, spec = runner.train_policy(
        recipe, dataset, Path(args.run_dir), device=args.device, progress=False
    )
    if torch.device(args.device).type == "cuda":
        torch.cuda.synchronize()
    train_s = time.perf_counter() - tic
    from dm1.cli.types import torch_threads
    from dm1.eval import EvalSetup, LoadedPolicy, evaluate
    from dm1.nn import build_policy

    net = trainer.ema.module.cpu()
    tic = time.perf_counter()
    with torch_threads(1):
        loaded = LoadedPolicy(build_policy(spec, net), spec, dataset.normalizer)
        setup = EvalSetup.for_policy(
            loaded,
            episodes=args.episodes,
            num_envs=args.eval_workers,
            nfe=1,
            seed=recipe.evaluation.eval_seed,
            max_episode_steps=args.max_episode_steps,
        )
        result = evaluate(loaded.policy, setup)
    eval_s = time.perf_counter() - tic
    payload = {
        "device": device_label(args.device),
        "eval_workers": args.eval_workers,
        "epochs": args.epochs,
        "batch_size": recipe.training.batch_size,
        "train_steps": steps,
        "train_s": train_s,
        "steps_per_s": steps / train_s,
        "eval_s": eval_s,
        "episodes": result.episodes,
        "success_rate": result.success_rate,
        "success_ci95": list(result.success_ci95),
        "within_budget": train_s + eval_s <= args.budget_min * 60,
        "command": "python benchmarks/gpu_square.py " + " ".join(sys.argv[1:] if argv is None else argv),
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp:
        tmp.write_text(json.dumps(payload, indent=2) + "\n")
    print(json.dumps(payload, indent=2))
    return payload


if __name__ == "__main__":
    main()
