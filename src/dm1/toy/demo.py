"""``python -m dm1.toy.demo``: MF+Dispersion, MF and ReFlow on the 2-D toy mixture, at 1 and 128 NFE
(``--methods dp``: DDPM, at most its chain's 100 steps).

Prints a table of sliced W2, mode coverage and precision (see :mod:`dm1.toy`); the ``data`` row scores
fresh samples of the true mixture, i.e. the metrics' sampling-noise floor. ``--train-steps`` and
``--seed`` set the budget; the default takes under a minute per method on one CPU core.
"""

from __future__ import annotations

import argparse
import time

import torch

from dm1.losses import OBJECTIVES, Dispersion, InfoNCEL2
from dm1.nn import EMBEDDING_LAYERS, FlowPolicy, FlowVelocityNet, MLPObsEncoder
from dm1.samplers import SAMPLERS
from dm1.toy import ReferencePolicy, ToyMixture, evaluate_toy
from dm1.train import LogConfig, TrainConfig, train

__all__ = ["METHODS", "train_toy_policy"]

#: toy method name -> (objective, key of :data:`dm1.losses.OBJECTIVES`; with dispersion)
METHODS = {
    "mf_disp": ("meanflow", True),
    "mf": ("meanflow", False),
    "rf": ("reflow", False),
    "sc": ("shortcut", False),
    "dp": ("ddpm", False),
}


def _objective(method: str, net: FlowVelocityNet, alpha: float):
    """The objective of toy ``method`` over ``net`` and the sampler it names."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose from {list(METHODS)}")
    name, dispersed = METHODS[method]
    dispersion = Dispersion(net, list(EMBEDDING_LAYERS), InfoNCEL2(0.5), alpha) if dispersed else None
    objective = OBJECTIVES[name](net, dispersion=dispersion)
    return objective, SAMPLERS[objective.default_sampler]()


def train_toy_policy(
    method: str,
    toy: ToyMixture,
    train_steps: int = 3000,
    seed: int = 0,
    alpha: float = 0.02,
    batch: int = 256,
) -> FlowPolicy:
    """Train ``method`` on ``toy`` and return the EMA policy (1 NFE by default)."""
    torch.manual_seed(seed)
    net = FlowVelocityNet((1, 2), MLPObsEncoder(1, hidden=64, out_dim=32), width=128, depth=2)
    objective, sampler = _objective(method, net, alpha)
    gen = torch.Generator().manual_seed(seed)
    config = TrainConfig(
        train_steps=train_steps,
        batch_size=batch,
        lr=2e-3,
        warmup_steps=100,
        min_lr_ratio=1.0,
        grad_clip=None,
        ema_decay=0.99,
        seed=seed,
    )
    result = train(
        objective, lambda: toy.sample(config.batch_size, gen), config, log=LogConfig(log_every=train_steps)
    )
    for dispersion in objective.dispersions:
        dispersion.remove()
    return FlowPolicy(result.ema.module, sampler)


HELP = (
    "Train MF + Disp, MF and ReFlow (--methods; dp: DDPM) on a 2-D mixture and print sliced W2, mode "
    "coverage and precision at each --nfe; the data row scores fresh samples of the true mixture (the "
    "metrics' noise floor). The default takes under a minute per method on one core."
)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="dm1-toy", description=HELP)
    parser.add_argument("--train-steps", type=int, default=3000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--methods", nargs="+", default=["mf_disp", "mf", "rf"], choices=list(METHODS))
    parser.add_argument("--nfe", nargs="+", type=int, default=[1, 128])
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    toy = ToyMixture()
    print(f"2-D toy: {toy.n_modes}-mode conditional mixture, {args.train_steps} steps, seed {args.seed}")
    print(f"{'method':<10}{'NFE':>5}{'sliced W2':>11}{'coverage':>10}{'precision':>11}{'train s':>9}")
    floor = evaluate_toy(ReferencePolicy(toy), toy, 0, seed=args.seed)
    print(
        f"{'data':<10}{'-':>5}{floor['sliced_w2']:>11.4f}{floor['mode_coverage']:>10.3f}{floor['precision']:>11.3f}{'-':>9}"
    )
    for method in args.methods:
        tic = time.perf_counter()
        policy = train_toy_policy(method, toy, args.train_steps, args.seed)
        seconds = time.perf_counter() - tic
        chain = getattr(getattr(policy.sampler, "schedule", None), "diffusion_steps", None)
        for nfe in sorted({min(k, chain or k) for k in args.nfe}):
            m = evaluate_toy(policy, toy, nfe, seed=args.seed)
            print(
                f"{method:<10}{nfe:>5}{m['sliced_w2']:>11.4f}{m['mode_coverage']:>10.3f}"
                f"{m['precision']:>11.3f}{seconds:>9.1f}"
            )


if __name__ == "__main__":
    main()
