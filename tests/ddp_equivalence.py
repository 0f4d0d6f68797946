"""Test script for ``torchrun``: train a few steps on fixed global batches and save rank 0's weights.

Every rank builds the same global batch per step (observations, actions and the objective's random
draws, given as ``given_noise`` / ``given_t`` / ``given_r``) and trains on its shard
(``DistributedContext.shard``) through the DDP-wrapped objective. Run with one process and with two,
the saved weights must agree (``tests/test_distributed.py``).

Usage: ``torchrun --nproc-per-node N tests/ddp_equivalence.py OUT_DIR``: writes ``OUT_DIR/<method>.pt``
for each of :data:`METHODS`.
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch
from tensordict import TensorDict

from dm1.losses import Dispersion, InfoNCEL2, MeanFlowLoss, ReFlowLoss
from dm1.nn import FlowVelocityNet, MLPObsEncoder
from dm1.train import total_loss
from dm1.utils.distributed import DistributedContext

BATCH, STEPS = 8, 3
METHODS = ("rf", "mf", "mf_disp", "mf_torch_jvp", "mf_fused", "mf_fused_disp")


def objective(method: str):
    torch.manual_seed(0)
    net = FlowVelocityNet((4, 2), MLPObsEncoder(3, hidden=16, out_dim=8), width=32, depth=1)
    if method == "rf":
        return ReFlowLoss(net)
    dispersion = (
        Dispersion(net, ["time_embed", "cond_embed"], InfoNCEL2(0.5), 0.5)
        if method.endswith("_disp")
        else None
    )
    jvp = "fused" if "fused" in method else "autograd" if method == "mf_torch_jvp" else "split"
    return MeanFlowLoss(net, dispersion=dispersion, jvp=jvp)


def global_batch(step: int) -> TensorDict:
    gen = torch.Generator().manual_seed(100 + step)
    t = torch.rand(BATCH, generator=gen) * 0.9 + 0.05
    r = torch.where(torch.arange(BATCH) % 2 == 0, t, t * torch.rand(BATCH, generator=gen))
    return TensorDict(
        {
            "observation": torch.randn(BATCH, 1, 3, generator=gen),
            "action": torch.rand(BATCH, 4, 2, generator=gen) * 2 - 1,
            "given_noise": torch.randn(BATCH, 4, 2, generator=gen),
            "given_t": t,
            "given_r": r,
        },
        [BATCH],
    )


def train(method: str, context: DistributedContext) -> dict[str, torch.Tensor]:
    """The network's weights after :data:`STEPS` steps of ``method`` on this rank's shards."""
    loss = objective(method)
    model = context.wrap(loss)
    optimizer = torch.optim.AdamW(loss.parameters(), lr=1e-2)
    for step in range(STEPS):
        optimizer.zero_grad(set_to_none=True)
        total_loss(model(global_batch(step)[context.shard(BATCH)])).backward()
        optimizer.step()
    return {k: v.detach().clone() for k, v in loss.velocity_net.state_dict().items()}


def main(out_dir: str) -> None:
    context = DistributedContext.from_env(backend="gloo")
    for method in METHODS:
        weights = train(method, context)
        if context.is_main:
            torch.save(weights, Path(out_dir) / f"{method}.pt")
    context.close()


if __name__ == "__main__":
    main(sys.argv[1])
