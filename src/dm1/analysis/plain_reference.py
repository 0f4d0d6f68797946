"""An independent page of plain torch: MeanFlow / ReFlow behaviour cloning on a robomimic HDF5 file.

The yardstick of ``docs/results.md`` ("learner"): it shares nothing with dm1's data loading, networks,
losses, samplers or trainer (only the evaluation, ``dm1.eval.evaluate``, so that both are scored on the
same scenes), so when dm1 and this page disagree on the same data and budget, the difference is in
dm1. Keep it small and obvious rather than configurable.

Learner: min-max normalisation of observations and actions to [-1, 1] over every demo; chunks of the
next ``horizon`` actions (the last repeated past a demo's end), of which ``--act-steps`` are executed;
the last ``--obs-horizon`` observations (the first repeated before a demo's start); the velocity net sees
``[x_t, sin/cos(t) 64-d, sin/cos(t - r) 64-d, observations]`` through Linear(256), 3 pre-LayerNorm
residual blocks (LN, SiLU, Linear, SiLU, Linear), LN, SiLU, Linear; AdamW lr ``--lr`` (3e-4), wd 0.01,
batch 256, constant or (``--cosine``) a linear warm-up of ``--warmup`` steps and a cosine decay to 0 at
the last step; EMA 0.999; MeanFlow with ``(r, t)`` from two logit-normal(-0.4, 1) draws, half the batch ``r = t``, JVP
target with tangent ``(v, 0, 1)``, plain MSE; ReFlow with ``t ~ U(0, 1)``. Both arms' observations
when the file has a ``robot1``; on Transport the results also count the milestones of
``dm1.analysis.task_progress``.

    python -m dm1.analysis.plain_reference --data data/can_low_dim_100.hdf5 --method mf --nfe 1 5 \\
        --out runs/plain/mf.json
"""

from __future__ import annotations

import argparse
import copy
import itertools
import json
import math
import time

import h5py
import numpy as np
import torch
from tensordict.nn import TensorDictModuleBase
from torch import nn
from torch.func import jvp

from dm1.analysis.task_progress import (  # the milestone counts dm1's checkpoints get
    MILESTONES,
    milestone_recorder,
)
from dm1.data.normalize import MinMaxNormalizer
from dm1.eval import EvalSetup, evaluate
from dm1.utils.atomic import atomic_path

ARM_KEYS = ["eef_pos", "eef_quat", "gripper_qpos"]


def obs_keys(demo_obs) -> list[str]:
    """The observation's keys in the env's order: each arm's end effector and gripper, then the objects."""
    arms = [f"robot{i}" for i in range(2) if f"robot{i}_eef_pos" in demo_obs]
    return [f"{arm}_{key}" for arm in arms for key in ARM_KEYS] + ["object"]


def load(path: str, horizon: int, history: int = 1):
    """(observation histories [N, history, D], action chunks [N, horizon, A], min-max stats), all demos,
    normalised."""
    with h5py.File(path) as f:
        names = sorted(f["data"].keys(), key=lambda s: int(s.split("_")[1]))
        keys = obs_keys(f[f"data/{names[0]}/obs"])
        obs = [np.concatenate([f[f"data/{n}/obs/{k}"][()] for k in keys], 1) for n in names]
        act = [f[f"data/{n}/actions"][()] for n in names]
    stats = {
        "observation": (np.concatenate(obs).min(0), np.concatenate(obs).max(0)),
        "action": (np.concatenate(act).min(0), np.concatenate(act).max(0)),
    }

    def norm(x, lo, hi):
        span = np.where(hi - lo < 1e-6, 1.0, hi - lo)
        return np.where(hi - lo < 1e-6, 0.0, 2 * (x - lo) / span - 1).astype(np.float32)

    chunks = []
    for a in act:
        a = norm(a, *stats["action"])
        chunks.append(a[np.minimum(np.arange(len(a))[:, None] + np.arange(horizon), len(a) - 1)])
    past = np.arange(history - 1, -1, -1)  # history-1 steps back ... now
    observations = np.concatenate(
        [norm(o, *stats["observation"])[np.maximum(np.arange(len(o))[:, None] - past, 0)] for o in obs]
    )
    return torch.from_numpy(observations), torch.from_numpy(np.concatenate(chunks)), stats


def sincos(t: torch.Tensor, dim: int = 64) -> torch.Tensor:
    freqs = torch.exp(-math.log(10000.0) * torch.arange(dim // 2) / (dim // 2))
    return torch.cat([(t[:, None] * freqs).sin(), (t[:, None] * freqs).cos()], -1)


class Block(nn.Module):
    def __init__(self, width: int):
        super().__init__()
        self.f = nn.Sequential(
            nn.LayerNorm(width), nn.SiLU(), nn.Linear(width, width), nn.SiLU(), nn.Linear(width, width)
        )

    def forward(self, h):
        return h + self.f(h)


class Net(nn.Module):
    """u(x_t, r, t, o) for chunks [B, H, A]."""

    def __init__(self, obs_dim: int, horizon: int, action_dim: int, width: int = 256):
        super().__init__()
        self.shape = (horizon, action_dim)
        self.inp = nn.Linear(horizon * action_dim + 128 + obs_dim, width)
        self.blocks = nn.Sequential(*[Block(width) for _ in range(3)])
        self.out = nn.Sequential(nn.LayerNorm(width), nn.SiLU(), nn.Linear(width, horizon * action_dim))

    def forward(self, x, r, t, o):
        h = torch.cat([x.flatten(1), sincos(t), sincos(t - r), o], -1)
        return self.out(self.blocks(self.inp(h))).view(-1, *self.shape)


def loss_fn(net: Net, o: torch.Tensor, a: torch.Tensor, method: str) -> torch.Tensor:
    e = torch.randn_like(a)
    if method == "rf":
        t = torch.rand(a.shape[0])
        r = t
    else:
        pair = torch.sigmoid(-0.4 + torch.randn(2, a.shape[0]))
        t, r = pair.max(0).values, pair.min(0).values
        r = torch.where(torch.rand(a.shape[0]) < 0.5, t, r)
    x = (1 - t[:, None, None]) * a + t[:, None, None] * e
    v = e - a
    if method == "rf":
        return (net(x, r, t, o) - v).pow(2).mean()
    tangents = (v, torch.zeros_like(r), torch.ones_like(t))
    u, dudt = jvp(lambda x_, r_, t_: net(x_, r_, t_, o), (x, r, t), tangents)
    return (u - (v - (t - r)[:, None, None] * dudt).detach()).pow(2).mean()


@torch.no_grad()
def sample(net: Net, o: torch.Tensor, steps: int, method: str) -> torch.Tensor:
    x = torch.randn(o.shape[0], *net.shape)
    grid = torch.linspace(1, 0, steps + 1)
    for t, s in itertools.pairwise(grid):
        tb, sb = t.expand(o.shape[0]), s.expand(o.shape[0])
        x = x - (t - s) * net(x, tb if method == "rf" else sb, tb, o)
    return x.clamp(-1, 1)


class Policy(TensorDictModuleBase):
    """``observation [*B, T, D]`` -> ``action [*B, H, A]`` with ``nfe`` network evaluations."""

    in_keys, out_keys = ["observation"], ["action"]

    def __init__(self, net: Net, nfe: int, method: str):
        super().__init__()
        self.net, self.nfe, self.method = net, nfe, method

    def forward(self, td):
        o = td["observation"]
        a = sample(self.net, o.reshape(-1, o.shape[-2] * o.shape[-1]), self.nfe, self.method)
        td["action"] = a.reshape(*o.shape[:-2], *a.shape[1:])
        return td


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True)
    p.add_argument("--task", default="can")
    p.add_argument("--method", choices=["mf", "rf"], default="mf")
    p.add_argument("--train-steps", type=int, default=10_000)
    p.add_argument("--chunk-len", type=int, default=4)
    p.add_argument("--act-steps", type=int, default=None, help="actions executed per chunk (default: all)")
    p.add_argument("--obs-horizon", type=int, default=1)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--cosine", action="store_true", help="warm-up, then cosine decay to 0")
    p.add_argument("--warmup", type=int, default=500)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--nfe", type=int, nargs="+", default=[1])
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--eval-seed", type=int, default=100)
    p.add_argument("--out", required=True, help="results JSON")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    obs, chunks, stats = load(args.data, args.chunk_len, args.obs_horizon)
    obs = obs.flatten(1)
    net = Net(obs.shape[1], args.chunk_len, chunks.shape[2])
    ema = copy.deepcopy(net).requires_grad_(False)
    opt = torch.optim.AdamW(net.parameters(), lr=args.lr, weight_decay=0.01)
    steps, warm = args.train_steps, args.warmup

    def lr_factor(step: int) -> float:
        if not args.cosine:
            return 1.0
        if step < warm:
            return (step + 1) / warm
        return 0.5 * (1 + math.cos(math.pi * (step - warm) / max(1, steps - warm)))

    schedule = torch.optim.lr_scheduler.LambdaLR(opt, lr_factor)
    tic = time.time()
    for step in range(args.train_steps):
        i = torch.randint(len(obs), (256,))
        loss = loss_fn(net, obs[i], chunks[i], args.method)
        opt.zero_grad()
        loss.backward()
        opt.step()
        schedule.step()
        with torch.no_grad():
            for pe, pn in zip(ema.parameters(), net.parameters(), strict=True):
                pe.lerp_(pn, 0.001)
        if step % 1000 == 0:
            print(f"step {step} loss {loss.item():.4f} {time.time() - tic:.0f} s", flush=True)
    results = {"train_s": time.time() - tic}
    norm = MinMaxNormalizer(
        {k: (torch.from_numpy(lo), torch.from_numpy(hi)) for k, (lo, hi) in stats.items()}
    )
    for nfe in args.nfe:
        policy = Policy(ema, nfe, args.method)
        reached: list[dict[str, bool]] = []
        callback = milestone_recorder(args.task, norm, reached) if args.task in MILESTONES else None
        setup = EvalSetup(
            args.task,
            episodes=args.episodes,
            seed=args.eval_seed,
            normalizer=norm,
            obs_horizon=args.obs_horizon,
            act_steps=args.act_steps,
        )
        r = evaluate(policy, setup, episode_callback=callback)
        results[f"nfe{nfe}"] = {"success_rate": r.success_rate, "success_ci95": list(r.success_ci95)}
        if reached:
            results[f"nfe{nfe}"]["milestones"] = {key: sum(row[key] for row in reached) for key in reached[0]}
        print(f"NFE {nfe}: {results[f'nfe{nfe}']}", flush=True)
    with atomic_path(args.out) as tmp:
        tmp.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
