"""An independent page of plain torch: Diffusion Policy (DDPM, Chi et al.'s low-dim setup) on a robomimic
HDF5 file, and a server that lets ``dm1.eval --policy-command`` score it on dm1's scenes.

The yardstick of dm1's own DP (``dm1.losses.DDPMLoss``, ``dm1.nn.ConditionalUnet1D``, the ``dp``
preset): it shares no code with dm1 (no data loading, network, schedule, sampler, trainer or protocol
code), only dm1's evaluation, through the policy-process protocol (``docs/envs.md``). When the two
disagree on the same data and budget, the difference is in dm1.

Learner, as DP's robomimic low-dim configs: observations and actions min-max normalised to [-1, 1] over
every demo; windows of 16 frames starting one frame before the current step (the demo's first frame
repeated before its start, its last after its end), whose first 2 frames are the observation and whose 16
actions are the target; a 1-D temporal U-Net (``--dims``: DP's is 256/512/1024, dm1's ``dp`` preset
32/64/128; kernel 5, GroupNorm 8, Mish, FiLM scale and bias from ``[sinusoidal(k) -> 4x -> Mish -> 1x,
flattened observations]``); DDPM with 100 levels, ``squaredcos_cap_v2`` betas, noise prediction, plain
MSE; AdamW ``--lr`` (1e-4), betas (0.95, 0.999), weight decay 1e-6, batch 256, 500 warm-up steps and a
cosine to 0; an EMA of power 0.75 up to 0.9999. Sampling: DDPM over all 100 levels (``fixed_small``
variance) or DDIM (eta 0, evenly spaced levels) at fewer, the predicted clean chunk clipped to [-1, 1];
actions 1..8 of the chunk (action 0 is the previous step's) are returned and executed.

    python studies/plain_ddpm.py train --data data/square_low_dim_200_noise0.1.hdf5 --steps 3600 \\
        --out runs/plain_ddpm/square.pt
    python -m dm1.eval --task square --seed 7 --episodes 50 --num-envs 2 --out runs/plain_ddpm/ddim10.json \\
        --policy-command "python studies/plain_ddpm.py serve --checkpoint runs/plain_ddpm/square.pt --nfe 10"
"""

from __future__ import annotations

import argparse
import base64
import copy
import csv
import json
import math
import os
import sys
import time

import h5py
import numpy as np
import torch
from torch import nn

ARM_KEYS = ["eef_pos", "eef_quat", "gripper_qpos"]
LEVELS, HORIZON, HISTORY, EXECUTED = 100, 16, 2, 8


# ---------------------------------------------------------------- data
def load_windows(path: str):
    """(frames [F, D] and actions [F, A], normalised, all demos end to end; windows [N, 3]: the start,
    the demo's first and its last frame, as frame indices; min-max stats; the observation keys)."""
    with h5py.File(path, "r") as f:
        names = sorted(f["data"].keys(), key=lambda s: int(s.split("_")[1]))
        first = f[f"data/{names[0]}/obs"]
        arms = [f"robot{i}" for i in range(2) if f"robot{i}_eef_pos" in first]
        keys = [f"{a}_{k}" for a in arms for k in ARM_KEYS] + ["object"]
        obs = [np.concatenate([f[f"data/{n}/obs/{k}"][()] for k in keys], 1) for n in names]
        act = [f[f"data/{n}/actions"][()] for n in names]
    stats = {
        name: (np.concatenate(x).min(0), np.concatenate(x).max(0)) for name, x in (("obs", obs), ("act", act))
    }
    windows, offset = [], 0
    for o in obs:
        n = len(o)  # windows start one frame before the demo and end up to 7 frames past it (DP's padding)
        starts = offset + np.arange(-(HISTORY - 1), n - HORIZON + EXECUTED)
        windows.append(
            np.stack([starts, np.full_like(starts, offset), np.full_like(starts, offset + n - 1)], 1)
        )
        offset += n
    frames = torch.from_numpy(normalise(np.concatenate(obs), *stats["obs"]))
    actions = torch.from_numpy(normalise(np.concatenate(act), *stats["act"]))
    return frames, actions, torch.from_numpy(np.concatenate(windows)), stats, keys


def normalise(x, lo, hi):
    """``x`` in [-1, 1] over [lo, hi]; 0 where a feature does not vary."""
    span = np.where(hi - lo < 1e-4, 1.0, hi - lo)
    return np.where(hi - lo < 1e-4, 0.0, 2 * (x - lo) / span - 1).astype(np.float32)


def batch(frames, actions, windows, rows):
    """(observations [B, 2, D], action chunks [B, 16, A]) of the windows ``rows``."""
    start, first, last = windows[rows].unbind(1)
    idx = torch.maximum(torch.minimum(start[:, None] + torch.arange(HORIZON), last[:, None]), first[:, None])
    return frames[idx[:, :HISTORY]], actions[idx]


# ---------------------------------------------------------------- network
def step_features(k: torch.Tensor, dim: int) -> torch.Tensor:
    half = dim // 2
    angles = k.float()[:, None] * torch.exp(-math.log(10000.0) * torch.arange(half) / (half - 1))
    return torch.cat([angles.sin(), angles.cos()], -1)


class ConvNormMish(nn.Sequential):
    def __init__(self, cin, cout, kernel):
        super().__init__(nn.Conv1d(cin, cout, kernel, padding=kernel // 2), nn.GroupNorm(8, cout), nn.Mish())


class FiLMResidual(nn.Module):
    def __init__(self, cin, cout, cond, kernel):
        super().__init__()
        self.a, self.b = ConvNormMish(cin, cout, kernel), ConvNormMish(cout, cout, kernel)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond, 2 * cout))
        self.skip = nn.Conv1d(cin, cout, 1) if cin != cout else nn.Identity()

    def forward(self, x, c):
        scale, bias = self.film(c)[..., None].chunk(2, 1)
        return self.b(scale * self.a(x) + bias) + self.skip(x)


class TemporalUnet(nn.Module):
    """Noise [B, T, A] from noisy chunks [B, T, A], levels k [B] (integers) and flat observations [B, C]."""

    def __init__(self, action_dim, obs_dim, dims=(32, 64, 128), step_dim=64, kernel=5):
        super().__init__()
        self.step_dim, cond = step_dim, step_dim + obs_dim
        self.steps = nn.Sequential(
            nn.Linear(step_dim, 4 * step_dim), nn.Mish(), nn.Linear(4 * step_dim, step_dim)
        )
        pairs = list(zip((action_dim, *dims[:-1]), dims, strict=True))
        self.down = nn.ModuleList(
            nn.ModuleList(
                [
                    FiLMResidual(i, o, cond, kernel),
                    FiLMResidual(o, o, cond, kernel),
                    nn.Conv1d(o, o, 3, 2, 1) if n < len(pairs) - 1 else nn.Identity(),
                ]
            )
            for n, (i, o) in enumerate(pairs)
        )
        self.mid = nn.ModuleList([FiLMResidual(dims[-1], dims[-1], cond, kernel) for _ in range(2)])
        self.up = nn.ModuleList(
            nn.ModuleList(
                [
                    FiLMResidual(2 * o, i, cond, kernel),
                    FiLMResidual(i, i, cond, kernel),
                    nn.ConvTranspose1d(i, i, 4, 2, 1),
                ]
            )
            for i, o in reversed(pairs[1:])
        )
        self.head = nn.Sequential(ConvNormMish(dims[0], dims[0], kernel), nn.Conv1d(dims[0], action_dim, 1))

    def forward(self, x, k, obs):
        c = torch.cat([self.steps(step_features(k, self.step_dim)), obs], -1)
        h, skips = x.transpose(1, 2), []
        for res1, res2, down in self.down:
            h = res2(res1(h, c), c)
            skips.append(h)
            h = down(h)
        for res in self.mid:
            h = res(h, c)
        for res1, res2, up in self.up:
            h = up(res2(res1(torch.cat([h, skips.pop()], 1), c), c))
        return self.head(h).transpose(1, 2)


# ---------------------------------------------------------------- diffusion
def alpha_bars() -> torch.Tensor:
    """[LEVELS] cumulative products of ``1 - beta`` (``squaredcos_cap_v2``)."""

    def f(s):
        return math.cos((s + 0.008) / 1.008 * math.pi / 2) ** 2

    betas = torch.tensor([min(1 - f((i + 1) / LEVELS) / f(i / LEVELS), 0.999) for i in range(LEVELS)])
    return torch.cumprod(1 - betas, 0)


@torch.no_grad()
def sample(net, obs, action_dim, nfe, generator=None) -> torch.Tensor:
    """[B, 16, A] chunks for flat observations [B, C]: DDPM (``nfe`` = 100) or DDIM at ``nfe`` levels."""
    abar = alpha_bars()
    x = torch.randn(obs.shape[0], HORIZON, action_dim, generator=generator)
    levels = list(range(LEVELS - 1, -1, -LEVELS // nfe))
    for n, k in enumerate(levels):
        prev = levels[n + 1] if n + 1 < len(levels) else -1
        a, a_prev = abar[k], (abar[prev] if prev >= 0 else torch.tensor(1.0))
        eps = net(x, torch.full((x.shape[0],), k), obs)
        x0 = ((x - (1 - a).sqrt() * eps) / a.sqrt()).clamp(-1, 1)
        if nfe == LEVELS:  # the posterior q(x_{k-1} | x_k, x0), fixed_small variance
            beta = 1 - a / a_prev
            x = (a_prev.sqrt() * beta * x0 + (1 - beta).sqrt() * (1 - a_prev) * x) / (1 - a)
            if prev >= 0:
                x = x + (beta * (1 - a_prev) / (1 - a)).clamp_min(1e-20).sqrt() * torch.randn(
                    x.shape, generator=generator
                )
        else:
            eps = (x - a.sqrt() * x0) / (1 - a).sqrt()
            x = a_prev.sqrt() * x0 + (1 - a_prev).sqrt() * eps
    return x


# ---------------------------------------------------------------- training
def train(args) -> None:
    torch.manual_seed(args.seed)
    frames, actions, windows, stats, keys = load_windows(args.data)
    net = TemporalUnet(actions.shape[1], HISTORY * frames.shape[1], tuple(args.dims))
    ema = copy.deepcopy(net).requires_grad_(False)
    opt = torch.optim.AdamW(net.parameters(), lr=args.lr, betas=(0.95, 0.999), weight_decay=1e-6)
    warm = 500

    def lr_factor(step):
        if step < warm:
            return step / warm
        return 0.5 * (1 + math.cos(math.pi * (step - warm) / max(1, args.steps - warm)))

    sched = torch.optim.lr_scheduler.LambdaLR(opt, lr_factor)
    abar = alpha_bars()
    log_path = args.out.removesuffix(".pt") + "_train_log.csv"
    t0, running, rows = time.perf_counter(), [], []
    for step in range(args.steps):
        obs, x0 = batch(frames, actions, windows, torch.randint(len(windows), (args.batch,)))
        k = torch.randint(LEVELS, (x0.shape[0],))
        eps = torch.randn_like(x0)
        a = abar[k][:, None, None]
        loss = nn.functional.mse_loss(net(a.sqrt() * x0 + (1 - a).sqrt() * eps, k, obs.flatten(1)), eps)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        decay = min(1 - step**-0.75, 0.9999) if step > 1 else 0.0  # DP's EMA warm-up, power 0.75
        with torch.no_grad():
            for e, p in zip(ema.parameters(), net.parameters(), strict=True):
                e.lerp_(p, 1 - decay)
        running.append(loss.item())
        if (step + 1) % 100 == 0:
            rows.append([step + 1, f"{np.mean(running):.5f}", f"{time.perf_counter() - t0:.1f}"])
            print(
                f"step {step + 1} loss {np.mean(running):.4f} {time.perf_counter() - t0:.0f} s",
                file=sys.stderr,
            )
            running = []
    with open(log_path + ".tmp", "w", newline="") as log:
        csv.writer(log).writerows([["step", "loss", "seconds"], *rows])
    os.replace(log_path + ".tmp", log_path)
    state = {
        "ema": ema.state_dict(),
        "dims": list(args.dims),
        "stats": {name: [lo.tolist(), hi.tolist()] for name, (lo, hi) in stats.items()},
        "obs_keys": keys,
        "task": args.task,
        "train_seconds": time.perf_counter() - t0,
    }
    torch.save(state, args.out + ".tmp")
    os.replace(args.out + ".tmp", args.out)


# ---------------------------------------------------------------- serving (dm1's policy-process protocol)
def encode(x: np.ndarray) -> dict:
    x = np.ascontiguousarray(x, dtype="<f4")
    return {"dtype": "float32", "shape": list(x.shape), "data": base64.b64encode(x.tobytes()).decode()}


def decode(m: dict) -> np.ndarray:
    dtype = {"float32": "<f4", "uint8": "u1"}[m["dtype"]]
    return np.frombuffer(base64.b64decode(m["data"]), dtype=dtype).reshape(m["shape"])


def serve(args) -> None:
    torch.set_num_threads(1)
    state = torch.load(args.checkpoint, weights_only=True)
    (lo, hi), (alo, ahi) = (np.array(state["stats"][name]) for name in ("obs", "act"))
    net = TemporalUnet(len(alo), HISTORY * len(lo), tuple(state["dims"]))
    net.load_state_dict(state["ema"])
    net.eval()
    spec = {
        "task": state["task"],
        "chunk_len": EXECUTED,
        "action_dim": len(alo),
        "obs_dim": len(lo),
        "obs_horizon": HISTORY,
        "obs_keys": state["obs_keys"],
        "act_steps": EXECUTED,
        "method": "plain_ddpm",
    }
    generator = torch.Generator()
    span = np.where(ahi - alo < 1e-4, 0.0, ahi - alo)
    for line in sys.stdin:
        message = json.loads(line)
        if message["type"] == "hello":
            reply = {"type": "hello", "protocol": 1, "spec": spec}
        elif message["type"] == "act":
            obs = torch.from_numpy(normalise(decode(message["observation"]["observation"]), lo, hi))
            generator.manual_seed(int(message["seed"][0]))
            chunk = sample(net, obs.flatten(1), len(alo), args.nfe, generator)[:, 1 : 1 + EXECUTED].numpy()
            reply = {"type": "action", "action": encode((chunk + 1) / 2 * span + alo)}
        else:
            return
        print(json.dumps(reply), flush=True)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", help="train on a robomimic HDF5 file; write the EMA weights and statistics")
    t.add_argument("--data", required=True)
    t.add_argument("--out", required=True, help="checkpoint path (.pt); the loss log goes beside it")
    t.add_argument("--task", default="square")
    t.add_argument("--steps", type=int, default=3600)
    t.add_argument("--batch", type=int, default=256)
    t.add_argument("--lr", type=float, default=1e-4)
    t.add_argument("--dims", type=int, nargs="+", default=[32, 64, 128])
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--threads", type=int, default=1)
    s = sub.add_parser("serve", help="serve a checkpoint over dm1's policy-process protocol (stdin/stdout)")
    s.add_argument("--checkpoint", required=True)
    s.add_argument("--nfe", type=int, default=LEVELS, help="100: DDPM; fewer: DDIM at that many levels")
    args = p.parse_args(argv)
    if args.command == "serve" and (args.nfe < 1 or LEVELS % args.nfe):
        p.error(f"--nfe must divide {LEVELS} (DDIM's levels are evenly spaced), got {args.nfe}")
    if args.command == "train":
        torch.set_num_threads(args.threads)
        train(args)
    else:
        serve(args)


if __name__ == "__main__":
    main()
