"""PPO fine-tuning of a zoo policy in a page of plain torch: the smallest independent version of
``dm1.finetune`` (issue 39), to tell whether its flat result is the method's or dm1's code.

What it shares with ``dm1.finetune``: the pretrained network and its normaliser (``load_policy``), the
env (:class:`~dm1.envs.RobosuiteGymEnv`, robosuite's sparse success reward) and the decision (one chunk:
its first ``act_steps`` actions executed, their rewards summed, discounting per decision). What it does
not share: everything else, written here: the 1-NFE chunk ``a = z - u(z, r=0, t=1)`` by hand, the
Gaussian exploration on the executed actions (one learnable log-std per step and action dimension,
clamped), the critic, the rollout loop (the envs stepped in turn, in this process), GAE, the clipped PPO
objective and its minibatches. Defaults are ``dm1.finetune``'s (``FinetuneConfig``).

    python studies/plain_ppo.py train --init zoo/square_mf_disp.pt --iterations 50 --out runs/plain_ppo/square
    python -m dm1.eval --checkpoint runs/plain_ppo/square/policy.pt --seed 7 --episodes 50 --num-envs 2

``train`` writes ``log.csv`` (one row per iteration) and ``policy.pt`` (a dm1 policy checkpoint: the
fine-tuned weights with the zoo policy's spec and normaliser, so ``dm1.eval`` scores it like any other).
"""

from __future__ import annotations

import argparse
import copy
import csv
import math
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from dm1.envs import RobosuiteGymEnv
from dm1.eval import load_policy
from dm1.tasks import get_task
from dm1.train.checkpoint import load_checkpoint, save_checkpoint


class Critic(nn.Module):
    def __init__(self, obs_dim: int) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(obs_dim, 256), nn.Tanh(), nn.Linear(256, 256), nn.Tanh(), nn.Linear(256, 1)
        )

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs).squeeze(-1)


def mean_chunk(net, obs: torch.Tensor, z: torch.Tensor, act_steps: int) -> torch.Tensor:
    """The 1-NFE MeanFlow chunk from noise ``z`` ``[B, H, A]`` (one jump from t = 1 to r = 0), clamped to
    the normalised action range, first ``act_steps`` actions: ``[B, act_steps, A]``."""
    b = z.shape[0]
    r, t = torch.zeros(b), torch.ones(b)
    u = net.velocity_from_features(z, net.time_features(r, t), net.cond_embed(obs[:, None]))
    return (z - u).clamp(-1.0, 1.0)[:, :act_steps]


def gaussian_log_prob(action, mean, log_std):
    var = torch.exp(2 * log_std)
    return (-((action - mean) ** 2) / (2 * var) - log_std - 0.5 * math.log(2 * math.pi)).flatten(1).sum(1)


def collect(envs, net, log_std, norm, spec, decisions_per_env: int, act_steps: int, gen: torch.Generator):
    """``decisions_per_env`` decisions in each env (reset at the start); returns the stacked arrays."""
    rows = {k: [] for k in ("obs", "z", "action", "log_prob", "reward", "terminal", "next_obs", "end")}
    finished = []
    for env, seed in envs:
        obs, _ = env.reset(seed=seed)
        ep_return = 0.0
        for _ in range(decisions_per_env):
            o = norm.normalize_tensor("observation", torch.from_numpy(obs["observation"]))[None]
            z = torch.randn((1, spec.chunk_len, spec.action_dim), generator=gen)
            with torch.no_grad():
                mean = mean_chunk(net, o, z, act_steps)
                action = mean + torch.exp(log_std) * torch.randn(mean.shape, generator=gen)
                log_prob = gaussian_log_prob(action, mean, log_std)
            env_actions = norm.denormalize_tensor("action", action.clamp(-1.0, 1.0))[0].numpy()
            reward, terminal, end = 0.0, False, False
            for a in env_actions:
                obs, r, terminated, truncated, _ = env.step(a)
                reward += r
                if terminated or truncated:
                    terminal, end = terminated, True
                    break
            next_o = norm.normalize_tensor("observation", torch.from_numpy(obs["observation"]))[None]
            ep_return += reward
            for key, value in (("obs", o), ("z", z), ("action", action), ("log_prob", log_prob)):
                rows[key].append(value)
            rows["reward"].append(torch.tensor([reward]))
            rows["terminal"].append(torch.tensor([terminal]))
            rows["end"].append(torch.tensor([end]))
            rows["next_obs"].append(next_o)
            if end:
                finished.append((bool(terminal), ep_return))
                ep_return = 0.0
                obs, _ = env.reset()
        rows["end"][-1] = torch.tensor([True])  # the env's last decision of the iteration: cut the trace
    return {k: torch.cat(v) for k, v in rows.items()}, finished


def advantages(batch, critic, gamma: float, lam: float):
    with torch.no_grad():
        value, next_value = critic(batch["obs"]), critic(batch["next_obs"])
    not_terminal = (~batch["terminal"]).float()
    delta = batch["reward"] + gamma * next_value * not_terminal - value
    adv = torch.zeros_like(delta)
    running = 0.0
    for i in reversed(range(len(delta))):
        running = delta[i] + gamma * lam * not_terminal[i] * (0.0 if batch["end"][i] else running)
        adv[i] = running
    return adv, adv + value


def train(args) -> None:
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    loaded = load_policy(args.init)
    spec, norm = loaded.spec, loaded.normalizer
    if spec.obs_horizon != 1:
        raise SystemExit(f"plain_ppo: {args.init} sees {spec.obs_horizon} observations; this page takes 1")
    net = loaded.policy.velocity_net.train()
    act_steps = spec.act_steps or spec.chunk_len
    task = get_task(spec.task)
    envs = [
        RobosuiteGymEnv(task, (), max_episode_steps=task.max_episode_steps, seed=0) for _ in range(args.envs)
    ]
    log_std = nn.Parameter(torch.full((act_steps, spec.action_dim), math.log(args.init_std)))
    critic = Critic(spec.obs_dim)
    opt = torch.optim.AdamW(
        [
            {"params": list(net.parameters()), "lr": args.actor_lr},
            {"params": [log_std], "lr": args.std_lr, "weight_decay": 0.0},
            {"params": list(critic.parameters()), "lr": args.critic_lr},
        ]
    )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    gen = torch.Generator().manual_seed(args.seed)
    tic, fields = time.perf_counter(), None
    with (out / "log.csv").open("w", newline="") as log:
        for it in range(args.iterations):
            seeds = [
                (env, 10**6 + 1000 * args.seed + 10 * it + i) for i, env in enumerate(envs)
            ]  # not eval's
            bounded = log_std.detach().clamp(math.log(args.min_std), math.log(args.max_std))
            batch, finished = collect(
                seeds, net, bounded, norm, spec, args.decisions // args.envs, act_steps, gen
            )
            adv, ret = advantages(batch, critic, args.gamma, args.gae_lambda)
            actor_on = it >= args.critic_warmup
            stats = {"clip_fraction": [], "approx_kl": [], "value_loss": []}
            for _ in range(args.ppo_epochs):
                for idx in torch.randperm(len(adv), generator=gen).split(args.minibatch):
                    a = adv[idx]
                    a = (a - a.mean()) / (a.std() + 1e-8)
                    mean = mean_chunk(net, batch["obs"][idx], batch["z"][idx], act_steps)
                    clamped = log_std.clamp(math.log(args.min_std), math.log(args.max_std))
                    ratio = torch.exp(
                        gaussian_log_prob(batch["action"][idx], mean, clamped) - batch["log_prob"][idx]
                    )
                    policy_loss = -torch.min(ratio * a, ratio.clamp(1 - args.clip, 1 + args.clip) * a).mean()
                    value_loss = (critic(batch["obs"][idx]) - ret[idx]).pow(2).mean()
                    loss = value_loss + (policy_loss if actor_on else 0.0)
                    opt.zero_grad(set_to_none=True)
                    loss.backward()
                    nn.utils.clip_grad_norm_(
                        [*net.parameters(), log_std, *critic.parameters()], args.max_grad_norm
                    )
                    if not actor_on:
                        for p in [*net.parameters(), log_std]:
                            p.grad = None
                    opt.step()
                    with torch.no_grad():
                        stats["clip_fraction"].append(((ratio - 1).abs() > args.clip).float().mean().item())
                        stats["approx_kl"].append(((ratio - 1) - ratio.log()).mean().item())
                        stats["value_loss"].append(value_loss.item())
            with torch.no_grad():
                var_ret = ret.var()
                ev = float(1 - (ret - critic(batch["obs"])).var() / var_ret) if var_ret > 0 else float("nan")
            row = {
                "iteration": it + 1,
                "episodes": len(finished),
                "successes": sum(s for s, _ in finished),
                "mean_return": float(np.mean([r for _, r in finished])) if finished else float("nan"),
                "std": float(
                    torch.exp(log_std.detach().clamp(math.log(args.min_std), math.log(args.max_std))).mean()
                ),
                "clip_fraction": float(np.mean(stats["clip_fraction"])),
                "approx_kl": float(np.mean(stats["approx_kl"])),
                "value_loss": float(np.mean(stats["value_loss"])),
                "explained_variance": ev,
                "minutes": (time.perf_counter() - tic) / 60,
            }
            if fields is None:
                fields = list(row)
                writer = csv.DictWriter(log, fields)
                writer.writeheader()
            writer.writerow(row)
            log.flush()
            print(
                " ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()),
                flush=True,
            )
    state = load_checkpoint(args.init, required=("ema", "extra"))
    save_checkpoint(
        {"step": args.iterations, "ema": copy.deepcopy(net.state_dict()), "extra": state["extra"]},
        out / "policy.pt",
    )
    print(f"wrote {out / 'policy.pt'}")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", help="fine-tune a zoo policy with PPO; write log.csv and policy.pt")
    t.add_argument("--init", required=True)
    t.add_argument("--out", required=True)
    t.add_argument("--iterations", type=int, default=100)
    t.add_argument("--decisions", type=int, default=400)
    t.add_argument("--envs", type=int, default=2)
    t.add_argument("--ppo-epochs", type=int, default=4)
    t.add_argument("--minibatch", type=int, default=200)
    t.add_argument("--actor-lr", type=float, default=1e-5)
    t.add_argument("--std-lr", type=float, default=1e-3)
    t.add_argument("--critic-lr", type=float, default=1e-3)
    t.add_argument("--clip", type=float, default=0.1)
    t.add_argument("--gamma", type=float, default=0.99)
    t.add_argument("--gae-lambda", type=float, default=0.95)
    t.add_argument("--init-std", type=float, default=0.05)
    t.add_argument("--min-std", type=float, default=0.01)
    t.add_argument("--max-std", type=float, default=0.2)
    t.add_argument("--critic-warmup", type=int, default=2)
    t.add_argument("--max-grad-norm", type=float, default=1.0)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    train(args)


if __name__ == "__main__":
    main()
