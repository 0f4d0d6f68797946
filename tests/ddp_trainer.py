"""Test script for ``torchrun``: ``dm1.train.Trainer`` with several processes, interrupted and resumed.

``torchrun --nproc-per-node 2 tests/ddp_trainer.py OUT_DIR``: run ``straight`` trains 20 steps; run
``killed`` stops after step 15 (checkpoint at 10) and is resumed to 20. Rank 0 saves the final weights of
both (``OUT_DIR/<run>.pt``); each rank draws its own batches from a generator seeded with its rank.
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch
from tensordict import TensorDict

from dm1.losses import Dispersion, InfoNCEL2, MeanFlowLoss
from dm1.nn import FlowVelocityNet, MLPObsEncoder
from dm1.train import LogConfig, TrainConfig, Trainer
from dm1.utils.distributed import DistributedContext


class _Stop(Exception):
    pass


def run(out: Path, context: DistributedContext, stop_at: int | None = None, resume: bool = False) -> Trainer:
    torch.manual_seed(0 + context.rank)
    net = FlowVelocityNet((2, 2), MLPObsEncoder(2, hidden=16, out_dim=8), width=32, depth=1)
    objective = MeanFlowLoss(net, dispersion=Dispersion(net, ["cond_embed"], InfoNCEL2(0.5), 0.5))
    gen = torch.Generator().manual_seed(1 + context.rank)

    def next_batch() -> TensorDict:
        data = {
            "observation": torch.randn(4, 1, 2, generator=gen),
            "action": torch.rand(4, 2, 2, generator=gen),
        }
        return TensorDict(data, [4])

    config = TrainConfig(train_steps=20, lr=3e-3, warmup_steps=0, min_lr_ratio=1.0)
    log = LogConfig(log_every=1, checkpoint_every=10, tensorboard=False)
    trainer = Trainer(
        objective,
        next_batch,
        config,
        log=log,
        out_dir=out,
        batch_generator=gen,
        resume=resume,
        distributed=context,
    )

    def on_log(row: dict) -> None:
        if stop_at is not None and row["step"] == stop_at:
            raise _Stop

    try:
        trainer.run(on_log)
    except _Stop:
        pass
    return trainer


def main(out_dir: str) -> None:
    out = Path(out_dir)
    context = DistributedContext.from_env(backend="gloo")
    straight = run(out / "straight", context)
    run(out / "killed", context, stop_at=15)
    resumed = run(out / "killed", context, resume=True)
    if context.is_main:
        for name, trainer in (("straight", straight), ("killed", resumed)):
            torch.save(
                {k: v.detach().clone() for k, v in trainer.net.state_dict().items()}, out / f"{name}.pt"
            )
    context.close()


if __name__ == "__main__":
    main(sys.argv[1])
