"""How well trained policies fit their demonstrations, without closed-loop rollouts.

    python studies/fit_report.py --data data/can_low_dim_100.hdf5 \\
        --checkpoints runs/ablation_can/mf_former/checkpoint.pt runs/ablation_can/mf_default/checkpoint.pt

For each checkpoint (EMA weights), on up to ``--max-samples`` chunks of the demonstrations (evenly
spaced over the file; ``--split`` selects a mask), it prints

- the sample error at each ``--nfe``: mean squared distance per action entry (normalised units) between
  the policy's chunks and the demonstrated ones for the same observations (:func:`dm1.metrics.sample_error`);
- for MeanFlow checkpoints, the MeanFlow residual at fixed intervals ``(r, t)``
  (:func:`dm1.metrics.meanflow_residual`), the one-step query ``(0, 1)`` first;
- for flow-matching checkpoints (ReFlow, ShortCut), the flow-matching error at fixed times ``t``
  (the residual at ``r = t``).

A JSON with every number goes to ``--out`` if given.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from dm1.metrics import demo_batch, meanflow_residual, sample_error
from dm1.train import load_policy
from dm1.utils.atomic import atomic_path

INTERVALS = ((0.0, 1.0), (0.0, 0.5), (0.5, 1.0), (0.2, 0.8), (1.0, 1.0), (0.5, 0.5))
TIMES = (1.0, 0.8, 0.5, 0.2, 0.1, 0.05, 0.02)


def report(checkpoint: Path, data: Path, split: str | None, max_samples: int, nfe: list[int]) -> dict:
    trained = load_policy(checkpoint)
    batch = demo_batch(trained, data, split, max_samples)
    net = trained.policy.velocity_net
    out = {"sample_error": {k: sample_error(trained.policy, batch, k) for k in nfe}}
    if trained.spec.sampler == "meanflow":
        out["residual"] = {f"({r:g}, {t:g})": meanflow_residual(net, batch, r, t) for r, t in INTERVALS}
    else:
        out["flow_error"] = {f"t={t:g}": meanflow_residual(net, batch, t, t) for t in TIMES}
    return out


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoints", nargs="+", required=True)
    p.add_argument("--data", required=True)
    p.add_argument("--split", default=None, help="mask of the file to use (default: every demo)")
    p.add_argument("--max-samples", type=int, default=2048)
    p.add_argument("--nfe", type=int, nargs="+", default=[1, 5])
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    results = {}
    for checkpoint in args.checkpoints:
        name = Path(checkpoint).parent.name
        results[name] = report(Path(checkpoint), Path(args.data), args.split, args.max_samples, args.nfe)
        for kind, values in results[name].items():
            print(f"{name:>24} {kind:>13}: " + "  ".join(f"{k} {v:.4f}" for k, v in values.items()))
    if args.out:
        with atomic_path(args.out) as tmp:
            tmp.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
