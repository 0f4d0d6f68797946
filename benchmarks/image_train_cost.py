"""Training steps per second of the image presets on a task, per batch size: the budget of the image plan.

The recipes' own network and objective (``dm1.recipe.runner.policy_spec`` / ``objective`` of the preset on
the task), a batch of random images and observations of the task's shapes, forward + backward + an Adam
step; the median of ``--repeats`` steps after 3 warm-up steps, at ``torch.set_num_threads(--threads)``.
``--backbones vit cnn`` measures the preset with each image backbone in turn (the ViT of 128-wide tokens,
the CNN of 64 channels), in one run. Writes ``benchmarks/out/image_train_cost_<task>.json``.

Command: ``python benchmarks/image_train_cost.py --task can --batch 32 64 128 --threads 2``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict

from dm1.nn import build_velocity_net
from dm1.recipe.presets import preset
from dm1.recipe.runner import objective, policy_spec
from dm1.tasks import get_task
from dm1.train import total_loss

#: what ``--backbones`` sets on the preset ("recipe": nothing)
BACKBONES = {
    "recipe": {},
    "vit": {"image_backbone": "vit", "image_embed": 128},
    "cnn": {"image_backbone": "cnn", "image_embed": 64},
}


def batch(spec, size: int) -> TensorDict:
    images = {
        f"{c}_image": torch.randint(
            0, 256, (size, spec.obs_horizon, 3, spec.image_size, spec.image_size), dtype=torch.uint8
        )
        for c in spec.cameras
    }
    return TensorDict(
        {
            "observation": torch.rand(size, spec.obs_horizon, spec.obs_dim) * 2 - 1,
            "action": torch.rand(size, spec.chunk_len, spec.action_dim) * 2 - 1,
            **images,
        },
        [size],
    )


def step_seconds(name: str, task: str, size: int, repeats: int, backbone: str = "recipe") -> float:
    recipe = preset(name, task).with_(**BACKBONES[backbone])
    spec = policy_spec(recipe, {"obs_dim": get_task(task).observation_dim("image"), "action_dim": 7})
    torch.manual_seed(0)
    loss = objective(recipe, build_velocity_net(spec))
    optim = torch.optim.AdamW(loss.parameters(), lr=recipe.training.lr)
    td = batch(spec, size)
    times = []
    for i in range(repeats + 3):
        start = time.perf_counter()
        optim.zero_grad(set_to_none=True)
        total_loss(loss(td)).backward()
        optim.step()
        if i >= 3:
            times.append(time.perf_counter() - start)
    return float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", default="can")
    parser.add_argument("--presets", nargs="+", default=["mf_disp_image", "mf_image", "rf_image"])
    parser.add_argument("--batch", nargs="+", type=int, default=[32, 64, 128])
    parser.add_argument("--backbones", nargs="+", choices=list(BACKBONES), default=["recipe"])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out"))
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rows = []
    for name in args.presets:
        for backbone in args.backbones:
            for size in args.batch:
                seconds = step_seconds(name, args.task, size, args.repeats, backbone)
                row = {"preset": name, "backbone": backbone, "batch": size, "step_s": seconds}
                rows.append(row | {"steps_per_s": 1 / seconds})
                print(
                    f"{name:14s} {backbone:6s} batch {size:4d}: {1e3 * seconds:7.1f} ms/step, "
                    f"{size / seconds:7.0f} samples/s"
                )
    report = {
        "task": args.task,
        "rows": rows,
        "torch_threads": torch.get_num_threads(),
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "command": (
            f"python benchmarks/image_train_cost.py --task {args.task} --presets {' '.join(args.presets)} "
            f"--backbones {' '.join(args.backbones)} --batch {' '.join(map(str, args.batch))} "
            f"--threads {args.threads}"
        ),
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"image_train_cost_{args.task}.json").write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
