"""An independent page of plain torch: MeanFlow / ReFlow behaviour cloning on a robomimic HDF5 file.

The yardstick of ``studies/history.md`` ("The learner"): it shares nothing with dm1's data loading, networks,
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
``studies/task_progress.py``.

Images (``--cameras``): the observation is then the arms' proprioception only (no ``object``), and each
camera's ``obs/<camera>_image`` (uint8 ``[H, W, 3]``) goes through its own small CNN: a random shift of up
to 4 pixels (replicate padding, then a random crop; training only), ``x / 255 - 0.5``, Conv(32, 8, stride
4), ReLU, Conv(64, 4, stride 2), ReLU, Conv(64, 3), ReLU, Linear(64), LayerNorm; the features of every
camera and history step join the proprioception in front of the velocity net. The encoder runs once per
batch, outside the JVP (the observation's tangent is 0), and is trained through ``u``.

    python studies/plain_reference.py --data data/can_low_dim_100.hdf5 --method mf --nfe 1 5 \\
        --out runs/plain/mf.json
    python studies/plain_reference.py --data data/can_image_200_noise0.1_agentview+robot0_eye_in_hand_84px.hdf5 \\
        --cameras agentview robot0_eye_in_hand --batch 128 --train-steps 12000 --out runs/plain/can_image.json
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
from task_progress import (  # the milestone counts dm1's checkpoints get
    MILESTONES,
    milestone_recorder,
)
from tensordict.nn import TensorDictModuleBase
from torch import nn
from torch.func import jvp

from dm1.data.normalize import MinMaxNormalizer
from dm1.eval import EvalSetup, evaluate
from dm1.utils.atomic import atomic_path

ARM_KEYS = ["eef_pos", "eef_quat", "gripper_qpos"]


def obs_keys(demo_obs, objects: bool = True) -> list[str]:
    """The observation's keys in the env's order: each arm's end effector and gripper, then (``objects``)
    the objects."""
    arms = [f"robot{i}" for i in range(2) if f"robot{i}_eef_pos" in demo_obs]
    return [f"{arm}_{key}" for arm in arms for key in ARM_KEYS] + (["object"] if objects else [])


def demo_names(f: h5py.File) -> list[str]:
    return sorted(f["data"].keys(), key=lambda s: int(s.split("_")[1]))


def history_index(lengths: list[int], history: int) -> np.ndarray:
    """[N, history] indices into the frames of all demos end to end: for each step, ``history - 1``
    steps back ... now, the demo's first frame repeated before its start."""
    past = np.arange(history - 1, -1, -1)
    starts = np.cumsum([0, *lengths[:-1]])
    return np.concatenate(
        [s + np.maximum(np.arange(n)[:, None] - past, 0) for s, n in zip(starts, lengths, strict=True)]
    )


def load(path: str, horizon: int, history: int = 1, objects: bool = True):
    """(observation histories [N, history, D], action chunks [N, horizon, A], min-max stats), all demos,
    normalised; ``objects=False``: the arms' proprioception only."""
    with h5py.File(path) as f:
        names = demo_names(f)
        keys = obs_keys(f[f"data/{names[0]}/obs"], objects)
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
    frames = np.concatenate([norm(o, *stats["observation"]) for o in obs])
    observations = frames[history_index([len(o) for o in obs], history)]
    return torch.from_numpy(observations), torch.from_numpy(np.concatenate(chunks)), stats


def load_images(path: str, cameras: list[str]) -> dict[str, torch.Tensor]:
    """camera -> uint8 [frames, 3, H, W], the frames of all demos end to end (as :func:`history_index`)."""
    with h5py.File(path) as f:
        names = demo_names(f)
        return {
            c: torch.from_numpy(np.concatenate([f[f"data/{n}/obs/{c}_image"][()] for n in names]))
            .permute(0, 3, 1, 2)
            .contiguous()
            for c in cameras
        }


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


def random_shift(x: torch.Tensor, pad: int = 4) -> torch.Tensor:
    """[B, 3, H, W] images, each translated by up to ``pad`` pixels."""
    b, _, h, w = x.shape
    x = nn.functional.pad(x, (pad,) * 4, mode="replicate")
    dy, dx = torch.randint(2 * pad + 1, (2, b))
    rows = (dy[:, None] + torch.arange(h))[:, None, :, None]
    cols = (dx[:, None] + torch.arange(w))[:, None, None, :]
    return x[torch.arange(b)[:, None, None, None], torch.arange(3)[None, :, None, None], rows, cols]


class CNN(nn.Module):
    """uint8 [B, 3, H, W] -> [B, 64]."""

    def __init__(self, size: int):
        super().__init__()
        self.conv = nn.Sequential(
            nn.Conv2d(3, 32, 8, stride=4),
            nn.ReLU(),
            nn.Conv2d(32, 64, 4, stride=2),
            nn.ReLU(),
            nn.Conv2d(64, 64, 3),
            nn.ReLU(),
            nn.Flatten(),
        )
        flat = self.conv(torch.zeros(1, 3, size, size)).shape[1]
        self.head = nn.Sequential(nn.Linear(flat, 64), nn.LayerNorm(64))

    def forward(self, x):
        x = x.float()
        if self.training:
            x = random_shift(x)
        return self.head(self.conv(x / 255 - 0.5))


class Encoder(nn.Module):
    """Proprioception [B, T, D] and each camera's uint8 [B, T, 3, H, W] -> [B, T * (D + 64 * cameras)]."""

    def __init__(self, cameras: list[str], size: int):
        super().__init__()
        self.cnns = nn.ModuleDict({c: CNN(size) for c in cameras})

    def forward(self, o, images: dict[str, torch.Tensor]):
        feats = [cnn(images[c].flatten(0, 1)).view(*o.shape[:2], -1) for c, cnn in self.cnns.items()]
        return torch.cat([o, *feats], -1).flatten(1)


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
    """``observation [*B, T, D]`` (and each camera's ``<camera>_image [*B, T, 3, H, W]``) ->
    ``action [*B, H, A]`` with ``nfe`` network evaluations."""

    def __init__(self, net: Net, nfe: int, method: str, encoder: Encoder | None = None):
        super().__init__()
        self.out_keys = ["action"]
        self.net, self.nfe, self.method, self.encoder = net, nfe, method, encoder
        self.in_keys = ["observation"] + [f"{c}_image" for c in (encoder.cnns if encoder else [])]

    @torch.no_grad()
    def forward(self, td):
        o = td["observation"]
        batch = o.shape[:-2]
        o = o.reshape(-1, *o.shape[-2:])
        if self.encoder is None:
            cond = o.flatten(1)
        else:
            images = {
                c: td[f"{c}_image"].reshape(-1, *td[f"{c}_image"].shape[-4:]) for c in self.encoder.cnns
            }
            cond = self.encoder(o, images)
        a = sample(self.net, cond, self.nfe, self.method)
        td["action"] = a.reshape(*batch, *a.shape[1:])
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
    p.add_argument("--cameras", nargs="+", default=[], help="image mode: these cameras and proprioception")
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--cosine", action="store_true", help="warm-up, then cosine decay to 0")
    p.add_argument("--warmup", type=int, default=500)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--nfe", type=int, nargs="+", default=[1])
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--eval-seed", type=int, default=100)
    p.add_argument("--num-envs", type=int, default=1, help="evaluation envs, each in its own process")
    p.add_argument("--out", required=True, help="results JSON")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    obs, chunks, stats = load(args.data, args.chunk_len, args.obs_horizon, objects=not args.cameras)
    images = load_images(args.data, args.cameras)
    size = next(iter(images.values())).shape[-1] if images else 0
    with h5py.File(args.data) as f:
        frames = torch.from_numpy(
            history_index([len(f[f"data/{n}/actions"]) for n in demo_names(f)], args.obs_horizon)
        )
    encoder = Encoder(args.cameras, size) if args.cameras else None
    cond_dim = (obs.shape[2] + 64 * len(args.cameras)) * args.obs_horizon
    net = Net(cond_dim, args.chunk_len, chunks.shape[2])
    modules = nn.ModuleList([net, encoder or nn.Identity()])  # trained together, EMA'd together
    ema = copy.deepcopy(modules).requires_grad_(False)
    opt = torch.optim.AdamW(modules.parameters(), lr=args.lr, weight_decay=0.01)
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
        i = torch.randint(len(obs), (args.batch,))
        cond = (
            obs[i].flatten(1)
            if encoder is None
            else encoder(obs[i], {c: x[frames[i]] for c, x in images.items()})
        )
        loss = loss_fn(net, cond, chunks[i], args.method)
        opt.zero_grad()
        loss.backward()
        opt.step()
        schedule.step()
        with torch.no_grad():
            for pe, pn in zip(ema.parameters(), modules.parameters(), strict=True):
                pe.lerp_(pn, 0.001)
        if step % 1000 == 0:
            print(f"step {step} loss {loss.item():.4f} {time.time() - tic:.0f} s", flush=True)
    results = {"train_s": time.time() - tic}
    norm = MinMaxNormalizer(
        {k: (torch.from_numpy(lo), torch.from_numpy(hi)) for k, (lo, hi) in stats.items()}
    )
    for nfe in args.nfe:
        policy = Policy(ema[0], nfe, args.method, ema[1] if encoder else None)
        reached: list[dict[str, bool]] = []
        callback = milestone_recorder(args.task, norm, reached) if args.task in MILESTONES else None
        setup = EvalSetup(
            args.task,
            episodes=args.episodes,
            seed=args.eval_seed,
            num_envs=args.num_envs,
            normalizer=norm,
            obs_horizon=args.obs_horizon,
            act_steps=args.act_steps,
            obs="image" if args.cameras else "low_dim",
            cameras=tuple(args.cameras),
            image_size=size or 84,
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
