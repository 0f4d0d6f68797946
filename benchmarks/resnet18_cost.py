"""What Diffusion Policy's image encoder would cost here (issue 40, item 2): a training step's encoder work
(forward + backward) for ResNet-18 with GroupNorm and a spatial-softmax readout on 76x76 crops of the
84x84 frames (Chi et al.'s choice) against dm1's CNN (:class:`~dm1.nn.ConvEncoder`) on the full frames,
both for the image Square recipe's batch: 128 observations x 2 cameras, one network per camera.

The ResNet-18 is written here (torchvision's layout: a 7x7 stride-2 stem, a 3x3 max-pool, four stages
of two basic blocks, 64-128-256-512 channels), each BatchNorm replaced by GroupNorm of 16-channel
groups and the pooled classifier by a 1x1 convolution to 32 keypoint maps and their spatial softmax
(expected x, y: 64 features), as in DP's robomimic encoder. Interleaved medians, ``--threads``
threads. Command (nothing else running)::

    python benchmarks/resnet18_cost.py --threads 2 --rounds 5

The ratio is what matters: at equal training minutes a network ``r`` times costlier trains ``r``
times fewer steps.
"""

from __future__ import annotations

import argparse
import json
import os
import platform

import torch
from torch import nn
from torch.nn import functional as F

from dm1.nn import ConvEncoder
from timing import interleaved_medians, write_result


def _norm(channels: int) -> nn.GroupNorm:
    return nn.GroupNorm(channels // 16, channels)


class _Block(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.norm1 = _norm(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.norm2 = _norm(cout)
        self.down = (
            nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), _norm(cout))
            if stride != 1 or cin != cout
            else nn.Identity()
        )

    def forward(self, x):
        y = F.relu(self.norm1(self.conv1(x)))
        return F.relu(self.norm2(self.conv2(y)) + self.down(x))


class ResNet18GN(nn.Module):
    """``[N, 3, S, S]`` -> ``[N, 2 * keypoints]`` (spatial-softmax keypoints of the last stage)."""

    def __init__(self, keypoints: int = 32) -> None:
        super().__init__()
        self.stem = nn.Sequential(
            nn.Conv2d(3, 64, 7, 2, 3, bias=False), _norm(64), nn.ReLU(), nn.MaxPool2d(3, 2, 1)
        )
        widths, stages, cin = (64, 128, 256, 512), [], 64
        for i, width in enumerate(widths):
            stages += [_Block(cin, width, 1 if i == 0 else 2), _Block(width, width, 1)]
            cin = width
        self.stages = nn.Sequential(*stages)
        self.keypoints = nn.Conv2d(512, keypoints, 1)

    def forward(self, x):
        maps = self.keypoints(self.stages(self.stem(x)))  # [N, K, h, w]
        n, k, h, w = maps.shape
        attention = maps.flatten(2).softmax(-1).view(n, k, h, w)
        ys = torch.linspace(-1, 1, h, device=x.device)
        xs = torch.linspace(-1, 1, w, device=x.device)
        return torch.cat([(attention.sum(2) * xs).sum(-1), (attention.sum(3) * ys).sum(-1)], dim=-1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--batch", type=int, default=128)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    cameras = 2
    frames = torch.randint(0, 256, (args.batch, 3, 84, 84), dtype=torch.uint8)
    crops = frames[:, :, 4:80, 4:80].float() / 255 - 0.5  # a 76x76 crop, as DP's random crop
    resnets = [ResNet18GN() for _ in range(cameras)]
    cnns = [ConvEncoder(84, 64) for _ in range(cameras)]

    def step(nets, inputs):
        for net in nets:
            net.zero_grad(set_to_none=True)
        sum(net(inputs).sum() for net in nets).backward()

    seconds = interleaved_medians(
        {"cnn_84": lambda: step(cnns, frames), "resnet18_gn_76": lambda: step(resnets, crops)},
        rounds=args.rounds,
        warmup=1,
    )
    payload = {
        "what": "image encoders' forward + backward for one image Square training batch (2 cameras)",
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "threads": args.threads,
        "batch": args.batch,
        "seconds": seconds,
        "resnet18_over_cnn": seconds["resnet18_gn_76"] / seconds["cnn_84"],
        "parameters": {
            "cnn_84": sum(p.numel() for p in cnns[0].parameters()),
            "resnet18_gn_76": sum(p.numel() for p in resnets[0].parameters()),
        },
    }
    write_result("resnet18_cost", payload)
    print(json.dumps({"resnet18_over_cnn": payload["resnet18_over_cnn"]}))


if __name__ == "__main__":
    main()
