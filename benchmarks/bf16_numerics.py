"""bfloat16 autocast on a MeanFlow step: numerics against float32 and the step time, side by side.

On the recipes' network (``PolicySpec`` defaults) and objective (the ``mf`` preset), batch 256, the same
batch and random draws: relative L2 error of the forward output ``u``, of the target, and of its JVP
correction term ``target - v = -(t - r) du/dt`` on the rows with ``r < t``; then interleaved step times.
Command: ``OMP_NUM_THREADS=1 python benchmarks/bf16_numerics.py`` (one torch thread).
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch
from tensordict import TensorDict

sys.path.insert(0, str(Path(__file__).parent))
from dm1.nn import PolicySpec, build_velocity_net
from dm1.recipe.presets import preset
from dm1.recipe.runner import objective
from dm1.train import total_loss
from timing import interleaved_medians


def main() -> None:
    torch.set_num_threads(1)
    torch.manual_seed(0)
    loss = objective(
        preset("mf", "can"), build_velocity_net(PolicySpec(chunk_len=4, action_dim=7, obs_dim=19))
    )
    td = TensorDict({"observation": torch.randn(256, 1, 19), "action": torch.rand(256, 4, 7) * 2 - 1}, [256])
    seen: list[tuple] = []
    split_target = loss._split_target

    def recording(td_, x_t, r, t, v, idx):
        u, target, features = split_target(td_, x_t, r, t, v, idx)
        seen.append((u.detach().float(), target.detach().float(), v, r < t))
        return u, target, features

    loss._split_target = recording
    for bf16 in (False, True):
        torch.manual_seed(1)
        with torch.autocast("cpu", torch.bfloat16, enabled=bf16):
            loss(td)
    (u32, t32, v, rows), (u16, t16, _, _) = seen

    def rel(a, b):
        return ((a - b).norm() / b.norm()).item()

    print(
        f"u: {rel(u16, u32):.4f}  target: {rel(t16[rows], t32[rows]):.4f}  "
        f"JVP term: {rel((t16 - v)[rows], (t32 - v)[rows]):.4f}  (relative L2, bf16 vs fp32)"
    )
    loss._split_target = split_target
    params = list(loss.parameters())

    def step(bf16: bool):
        def run():
            for p in params:
                p.grad = None
            with torch.autocast("cpu", torch.bfloat16, enabled=bf16):
                value = total_loss(loss(td))
            value.backward()

        return run

    med = interleaved_medians({"fp32": step(False), "bf16": step(True)}, rounds=20)
    print("step ms:", {k: round(v * 1e3, 2) for k, v in med.items()})


if __name__ == "__main__":
    main()
