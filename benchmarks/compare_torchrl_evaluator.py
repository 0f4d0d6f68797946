"""Probe: dm1.eval.evaluate versus torchrl.collectors.Evaluator on one Lift MeanFlow checkpoint.

Run (from the repository root; the checkpoint comes from the Lift sweep of docs/results.md):
  OMP_NUM_THREADS=1 MUJOCO_GL=egl .venv/bin/python benchmarks/compare_torchrl_evaluator.py \
    [--checkpoint runs/repro_lift_quick/mf_lift/checkpoint.pt] [--reps 2] [--episodes 10] [--parts 1,2,proc]

Per mode it prints each counted episode as (env seed, scene index = which reset of that env's seeded
sequence, success, length) and the wall time; results go to benchmarks/out/torchrl_evaluator.json.
Scenes are identified by hashing the reset observation against a reference built by resetting
make_env(seed) repeatedly (a robosuite scene is a function of the env seed and the reset count only).
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import json
import time
import warnings
from pathlib import Path

import torch
from tensordict.nn import TensorDictModuleBase

from dm1.envs import execute_chunks, make_env
from dm1.eval import EvalSetup, evaluate, load_policy
from dm1.eval.seeds import eval_base_seed
from dm1.utils.atomic import atomic_path

OUT = Path(__file__).parent / "out" / "torchrl_evaluator.json"
EVAL_SEED = 100
REF_RESETS = 25


def obs_hash(obs: torch.Tensor) -> str:
    """Hash of the last history frame of a reset observation ``[T_obs, obs_dim]``."""
    return hashlib.sha1(obs[-1].to(torch.float32).contiguous().numpy().round(5).tobytes()).hexdigest()[:12]


class Recorder(TensorDictModuleBase):
    """Logs (env row, scene hash) whenever the wrapped actor sees a reset step (``is_init``)."""

    def __init__(self, module: TensorDictModuleBase) -> None:
        super().__init__()
        self.module = module
        self.in_keys, self.out_keys = module.in_keys, module.out_keys
        self.log: list[tuple[int, str]] = []

    def forward(self, td):
        init = td.get("is_init", None)
        if init is not None:
            obs = td.get("observation")
            if td.batch_dims == 0:
                if bool(init.reshape(-1)[0]):
                    self.log.append((0, obs_hash(obs)))
            else:
                for row in init.reshape(td.shape[0], -1)[:, 0].nonzero().reshape(-1).tolist():
                    self.log.append((row, obs_hash(obs[row])))
        return self.module(td)


def env_kwargs(loaded, task):
    spec = loaded.spec
    return dict(
        obs=spec.obs,
        cameras=list(spec.cameras) or None,
        image_size=spec.image_size,
        normalizer=loaded.normalizer,
        obs_horizon=spec.obs_horizon,
        max_episode_steps=None,
    )


def reference_scenes(loaded, task, seeds):
    """{hash: (seed, reset index)} for the first REF_RESETS resets of each seed's env."""
    ref = {}
    for s in seeds:
        env = make_env(task, seed=s, **env_kwargs(loaded, task))
        for k in range(REF_RESETS):
            ref[obs_hash(env.reset()["observation"])] = (s, k)
        env.close()
    return ref


def padded_episodes(batch, ref) -> list[dict]:
    """Scene, success and length of each trajectory of a padded collector batch ``[n_traj, T]``."""
    mask, episodes = batch["collector", "mask"], []
    for i in range(batch.shape[0]):
        n = int(mask[i].sum())
        episodes.append(
            dict(
                scene=label(ref, obs_hash(batch["observation"][i, 0])),
                success=bool(batch["next", "success"][i, n - 1].item()),
                length=int(batch["next", "step_count"][i, n - 1].item()),
            )
        )
    return episodes


def label(ref, h):
    return list(ref.get(h, ("?", "?")))


# ---------------------------------------------------------------------------------------------- dm1


def run_dm1(loaded, task, episodes, num_envs, ref):
    got = []

    def cb(ep):
        got.append(
            dict(
                env_index=ep.env_index,
                index=ep.index,
                scene=label(ref, obs_hash(ep.trajectory["observation"][0])),
                success=bool(ep.success),
                length=int(ep.length),
            )
        )

    t0 = time.perf_counter()
    setup = EvalSetup.for_policy(loaded, episodes=episodes, num_envs=num_envs, nfe=1, seed=EVAL_SEED)
    res = evaluate(loaded.policy, setup, episode_callback=cb)
    wall = time.perf_counter() - t0
    return dict(
        mode=f"dm1.evaluate(num_envs={num_envs})",
        wall_s=wall,
        env_steps_per_s=res.env_steps_per_s,
        success_rate=res.success_rate,
        episodes=got,
        env_seeds=res.env_seeds,
    )


# ----------------------------------------------------------------------------------------- Evaluator


def build(loaded, task, num_envs):
    seed0 = eval_base_seed(EVAL_SEED, num_envs)
    env = make_env(task, num_envs=num_envs, seed=seed0, **env_kwargs(loaded, task))
    actor, env, _, _ = execute_chunks(loaded.policy, env, loaded.spec.act_steps, loaded.spec.chunk_len)
    return Recorder(actor), env


def run_evaluator(loaded, task, episodes, num_envs, ref, sampling, frames_per_batch=None, align_rng=False):
    """sampling: 'first_done' (Evaluator.evaluate) or 'per_env' (Evaluator.evaluate_episodes)."""
    from torchrl.collectors import Evaluator

    max_steps = 400
    captured = []

    def metrics_fn(batch):
        captured.append(batch)
        return {}

    seed0 = eval_base_seed(EVAL_SEED, num_envs)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed0)  # as dm1's roll_out_env does for its env 0
        t0 = time.perf_counter()
        actor, env = build(loaded, task, num_envs)
        ev = Evaluator(
            env,
            actor,
            num_trajectories=episodes,
            max_steps=max_steps,
            frames_per_batch=frames_per_batch,
            metrics_fn=metrics_fn,
            collector_kwargs={"traj_format": "padded"},
        )
        if align_rng:
            # one throw-away policy call, as dm1's Collector makes one at construction (same noise draw)
            with torch.no_grad():
                loaded.policy(
                    env.fake_tensordict().exclude("next").expand(1)
                    if num_envs == 1
                    else env.fake_tensordict().exclude("next")
                )
        t1 = time.perf_counter()
        if sampling == "first_done":
            metrics = ev.evaluate()
        else:
            eps = ev.evaluate_episodes()
        t2 = time.perf_counter()
        ev.shutdown()
        if not env.is_closed:
            env.close()
        t3 = time.perf_counter()
    loaded.policy.eval()  # Evaluator.evaluate leaves the policy in train mode
    starts = [dict(row=r, scene=label(ref, h)) for r, h in actor.log]
    got = []
    if sampling == "first_done":
        (batch,) = captured
        got = padded_episodes(batch, ref)
        extra = {k: (v.item() if hasattr(v, "item") else v) for k, v in metrics.items()}
    else:
        # episode k of env row i started at the k-th reset the recorder saw for row i
        per_row: dict[int, list] = {}
        for r, h in actor.log:
            per_row.setdefault(r, []).append(h)
        seen: dict[int, int] = {}
        for j in range(eps.shape[0]):
            i = int(eps["env_index"][j])
            k = seen.get(i, 0)
            seen[i] = k + 1
            got.append(
                dict(
                    env_index=i,
                    scene=label(ref, per_row[i][k]),
                    success=not bool(eps["truncated"][j]),
                    reward=float(eps["episode_reward"][j]),
                    length=int(eps["episode_length"][j]),
                )
            )
        extra = {}
    return dict(
        mode=f"Evaluator.{'evaluate' if sampling == 'first_done' else 'evaluate_episodes'}"
        f"({'ParallelEnv(2)' if num_envs > 1 else 'env'}"
        f"{f', frames_per_batch={frames_per_batch}' if frames_per_batch else ''}"
        f"{', +1 rng call' if align_rng else ''})",
        wall_s=t3 - t0,
        build_s=t1 - t0,
        eval_call_s=t2 - t1,
        episodes=got,
        started_scenes=starts,
        metrics=extra,
    )


def _actor_factory(policy, spec, env=None):
    # torchrl's process backend calls policy_factory() without the env (unbatched env: batch of one)
    if env is not None:
        return execute_chunks(policy, env, spec.act_steps, spec.chunk_len).actor
    from torchrl.modules import MultiStepActorWrapper

    from dm1.envs.chunking import _BatchOfOne

    return _BatchOfOne(
        MultiStepActorWrapper(
            policy,
            n_steps=spec.chunk_len,
            action_keys=["action"],
            replan_interval=spec.act_steps or spec.chunk_len,
        )
    )


def _env_factory(task, kwargs, seed, policy, spec):
    # the env must carry execute_chunks' primer (chunk cache, counter), so the worker builds it too
    return execute_chunks(policy, make_env(task, seed=seed, **kwargs), spec.act_steps, spec.chunk_len).env


def run_evaluator_process(loaded, task, episodes, ref):
    """backend='process' (MultiSyncCollector, 1 worker): needs env factory + picklable policy_factory."""
    from torchrl.collectors import Evaluator

    seed0 = eval_base_seed(EVAL_SEED, 1)
    captured = []
    t0 = time.perf_counter()
    try:
        ev = Evaluator(
            functools.partial(
                _env_factory, task, env_kwargs(loaded, task), seed0, loaded.policy, loaded.spec
            ),
            policy_factory=functools.partial(_actor_factory, loaded.policy, loaded.spec),
            num_trajectories=episodes,
            max_steps=None,  # max_steps=400 fails: the worker collector adds max_frames_per_traj next to the env's StepCounter
            frames_per_batch=50,
            backend="process",
            metrics_fn=lambda b: captured.append(b) or {},
            collector_kwargs={"traj_format": "padded"},
        )
        metrics = ev.evaluate()
        ev.shutdown()
    except Exception as err:  # report, do not hide
        return dict(mode="Evaluator(backend='process')", error=f"{type(err).__name__}: {err}"[:2000])
    wall = time.perf_counter() - t0
    got = []
    if captured:
        got = padded_episodes(captured[0], ref)
    return dict(
        mode="Evaluator(backend='process')",
        wall_s=wall,
        episodes=got,
        metrics={k: (v.item() if hasattr(v, "item") else v) for k, v in metrics.items()},
    )


# ---------------------------------------------------------------------------------------------- main


def show(r):
    print(f"\n== {r['mode']}: wall {r.get('wall_s', float('nan')):.2f} s", end="")
    if "eval_call_s" in r:
        print(f" (build {r['build_s']:.2f} s, evaluate call {r['eval_call_s']:.2f} s)", end="")
    print()
    if "error" in r:
        print("   ERROR:", r["error"][:600])
        return
    for e in r["episodes"]:
        print("  ", {k: v for k, v in e.items()})
    s = [e["success"] for e in r["episodes"]]
    print(f"   counted {len(s)}, successes {sum(s)}")
    if r.get("started_scenes") is not None:
        print("   scenes started (row, seed, reset):", [(d["row"], *d["scene"]) for d in r["started_scenes"]])
    if r.get("metrics"):
        print("   metrics:", r["metrics"])


def write_json(results: list) -> None:
    with atomic_path(OUT) as tmp:
        tmp.write_text(json.dumps(results, indent=1))


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--checkpoint", default="runs/repro_lift_quick/mf_lift/checkpoint.pt")
    p.add_argument("--reps", type=int, default=2)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--parts", default="1,2,proc")
    a = p.parse_args()
    parts = a.parts.split(",")
    torch.set_num_threads(1)
    warnings.filterwarnings("ignore", category=FutureWarning)
    loaded = load_policy(a.checkpoint)
    task = loaded.resolve_task()
    loaded.policy.nfe = 1
    loaded.policy.eval()
    base = eval_base_seed(EVAL_SEED, 1)
    t = time.perf_counter()
    ref = reference_scenes(loaded, task, [base, base + 1])
    print(
        f"task {task}, spec chunk_len={loaded.spec.chunk_len} act_steps={loaded.spec.act_steps}; "
        f"seeds {base}, {base + 1}; reference scenes built in {time.perf_counter() - t:.1f} s"
    )
    results = []
    for n in (1, 2):
        if str(n) not in parts:
            continue
        modes = [
            lambda n=n: run_dm1(loaded, task, a.episodes, n, ref),
            lambda n=n: run_evaluator(loaded, task, a.episodes, n, ref, "first_done"),
            lambda n=n: run_evaluator(loaded, task, a.episodes, n, ref, "first_done", frames_per_batch=50),
            lambda n=n: run_evaluator(loaded, task, a.episodes, n, ref, "per_env"),
        ]
        if n == 1:
            modes.append(
                lambda n=n: run_evaluator(loaded, task, a.episodes, n, ref, "per_env", align_rng=True)
            )
        for rep in range(a.reps):
            order = modes if rep % 2 == 0 else modes[::-1]
            for m in order:
                r = m()
                r.update(num_envs=n, rep=rep)
                show(r)
                results.append(r)
                write_json(results)
    if "proc" in parts:
        r = run_evaluator_process(loaded, task, a.episodes, ref)
        r.update(num_envs=1, rep=0)
        show(r)
        results.append(r)
        write_json(results)
    print("\n== wall-time summary (s)")
    for n in (1, 2):
        rows = [r for r in results if r["num_envs"] == n and "wall_s" in r]
        by = {}
        for r in rows:
            by.setdefault(r["mode"], []).append(r["wall_s"])
        for k, v in by.items():
            print(f"  n={n} {k}: {[round(x, 2) for x in v]}")


if __name__ == "__main__":
    main()
