"""Shared runner behind ``recipes/*.py``: demonstrations -> training -> evaluation per NFE -> MCAP -> table.

A recipe file is a :class:`Recipe` (plain configuration) and ``main(RECIPE)``. ``main`` parses the
command-line overrides (``--task --alpha --steps --train-steps --quick --out ...``) and runs:

1. demonstrations: ``<data-dir>/<task>_<obs>_<demos>.hdf5``, generated with :mod:`dm1.experts` if missing;
2. training: the recipe's objective on a :class:`~dm1.data.RobomimicDataset` replay buffer with
   :class:`~dm1.train.Trainer` (checkpoints and ``train_log.csv`` under ``--out``; ``--resume``);
3. evaluation of the EMA policy at each NFE (``eval_nfe<K>.json``), MCAP logs of the first episodes of the
   first NFE (``mcap/``), and a printed table.

Everything a run writes goes under ``--out`` (demonstrations go to the shared ``--data-dir`` cache).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import torch

from dm1.losses import (
    Covariance,
    Dispersion,
    Hinge,
    InfoNCECosine,
    InfoNCEL2,
    MeanFlowLoss,
    ReFlowLoss,
    ShortCutLoss,
)
from dm1.nn import PolicySpec, build_policy, build_velocity_net
from dm1.tasks import get_task
from dm1.train import TrainConfig, Trainer

__all__ = [
    "DISPERSIVE_LOSSES",
    "METHODS",
    "QUICK_IMAGE",
    "QUICK_LOW_DIM",
    "Recipe",
    "configure",
    "main",
    "run",
]

#: dispersive regularizer name -> class
DISPERSIVE_LOSSES = {
    "infonce_l2": InfoNCEL2,
    "infonce_cos": InfoNCECosine,
    "hinge": Hinge,
    "covariance": Covariance,
}
#: method -> (objective class, sampler name)
METHODS = {"mf": (MeanFlowLoss, "meanflow"), "sc": (ShortCutLoss, "shortcut"), "rf": (ReFlowLoss, "euler")}
#: ``--quick`` for low-dim recipes: a 2-core CPU budget of a few minutes
QUICK_LOW_DIM = {"demos": 100, "train_steps": 3000, "eval_episodes": 50, "nfe": (1,)}
#: ``--quick`` for image recipes: tiny, to show the pipeline end to end on CPU
QUICK_IMAGE = {
    "demos": 20,
    "train_steps": 400,
    "batch_size": 32,
    "eval_episodes": 6,
    "nfe": (1,),
    "num_envs": 1,
}


@dataclass(frozen=True)
class Recipe:
    """One configuration of the paper's experiments.

    Attributes:
        name: label used in results (e.g. ``"mf_disp"``).
        task, method (``"mf"``, ``"sc"``, ``"rf"``), dispersion (a key of :data:`DISPERSIVE_LOSSES` or
            ``None``), alpha (its weight), dispersion_kwargs, layers (hooked layer names).
        obs (``"low_dim"``/``"image"``), cameras, image_size.
        demos: number of demonstrations. horizon, act_steps (``None``: the whole chunk), obs_horizon.
        train_steps, batch_size, lr, warmup_steps, width, depth, ema_decay.
        jvp, flow_ratio, adaptive_p: :class:`~dm1.losses.MeanFlowLoss` options (MeanFlow only). The
            adaptive weight is on (``p = 1``, MeanFlow's best) although DM1's configs leave it off: on
            quick low-dim Lift it raised 1-NFE success from 0.80 to 0.93 (``docs/results.md``).
        nfe: step counts to evaluate. eval_episodes, eval_horizon (episode limit; ``None``: the task's
            robomimic horizon), num_envs, seed, mcap_episodes.
        quick: field overrides applied by ``--quick``.
    """

    name: str
    task: str = "lift"
    method: str = "mf"
    dispersion: str | None = None
    alpha: float = 0.5
    dispersion_kwargs: dict = field(default_factory=dict)
    layers: tuple[str, ...] = ("time_embed", "r_embed", "cond_embed")
    obs: str = "low_dim"
    cameras: tuple[str, ...] = ()
    image_size: int = 84
    demos: int = 200
    horizon: int = 4
    act_steps: int | None = None
    obs_horizon: int = 1
    train_steps: int = 30_000
    batch_size: int = 256
    lr: float = 3e-4
    warmup_steps: int = 200
    width: int = 256
    depth: int = 3
    ema_decay: float = 0.995
    jvp: str = "split"
    flow_ratio: float = 0.5
    adaptive_p: float = 1.0
    nfe: tuple[int, ...] = (1, 2, 5)
    eval_episodes: int = 50
    eval_horizon: int | None = None
    num_envs: int = 2
    seed: int = 0
    mcap_episodes: int = 2
    quick: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"unknown method {self.method!r}; choose from {sorted(METHODS)}")
        if self.dispersion is not None and self.dispersion not in DISPERSIVE_LOSSES:
            raise ValueError(
                f"unknown dispersion {self.dispersion!r}; choose from {sorted(DISPERSIVE_LOSSES)}"
            )
        get_task(self.task)
        if self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon}")
        if self.act_steps is not None and not 1 <= self.act_steps <= self.horizon:
            raise ValueError(f"act_steps must be in [1, horizon={self.horizon}], got {self.act_steps}")


def _parser(recipe: Recipe) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=f"dm1 recipe {recipe.name}: {recipe.method} on {recipe.task}")
    p.add_argument("--task", default=None, help=f"task (default {recipe.task})")
    p.add_argument("--alpha", type=float, default=None, help=f"dispersion weight (default {recipe.alpha})")
    p.add_argument(
        "--steps", type=int, nargs="+", default=None, help=f"NFE to evaluate (default {recipe.nfe})"
    )
    p.add_argument(
        "--train-steps", type=int, default=None, help=f"gradient steps (default {recipe.train_steps})"
    )
    p.add_argument("--demos", type=int, default=None, help=f"demonstrations (default {recipe.demos})")
    p.add_argument(
        "--horizon", type=int, default=None, help=f"action chunk length (default {recipe.horizon})"
    )
    p.add_argument(
        "--act-steps",
        type=int,
        default=None,
        help="actions executed per chunk (default: the whole chunk)",
    )
    p.add_argument(
        "--eval-episodes", type=int, default=None, help=f"episodes per NFE (default {recipe.eval_episodes})"
    )
    p.add_argument(
        "--num-envs", type=int, default=None, help=f"parallel eval envs (default {recipe.num_envs})"
    )
    p.add_argument("--seed", type=int, default=None, help=f"seed (default {recipe.seed})")
    p.add_argument("--quick", action="store_true", help=f"small CPU budget: {recipe.quick}")
    p.add_argument("--out", default=None, help="output folder (default runs/<name>_<task>)")
    p.add_argument("--data-dir", default="data", help="demonstration cache (default data/)")
    p.add_argument("--resume", action="store_true", help="continue from <out>/checkpoint.pt")
    return p


def _apply_overrides(recipe: Recipe, args: argparse.Namespace) -> Recipe:
    if args.quick:
        recipe = replace(recipe, **recipe.quick)
    overrides = {
        "task": args.task,
        "alpha": args.alpha,
        "nfe": tuple(args.steps) if args.steps else None,
        "train_steps": args.train_steps,
        "demos": args.demos,
        "horizon": args.horizon,
        "act_steps": args.act_steps,
        "eval_episodes": args.eval_episodes,
        "num_envs": args.num_envs,
        "seed": args.seed,
    }
    return replace(recipe, **{k: v for k, v in overrides.items() if v is not None})


def demonstrations(recipe: Recipe, data_dir: Path) -> Path:
    """The recipe's demonstration file, generated with the scripted expert if it does not exist."""
    path = data_dir / f"{recipe.task}_{recipe.obs}_{recipe.demos}.hdf5"
    if not path.exists():
        from dm1.experts import CollectSpec, collect

        spec = CollectSpec(recipe.task, recipe.obs, tuple(recipe.cameras), recipe.image_size)
        print(f"generating {recipe.demos} {recipe.task} demonstrations -> {path}")
        collect(spec, recipe.demos, path, seed=recipe.seed, workers=min(2, recipe.demos))
    return path


def _objective(recipe: Recipe, net):
    loss_cls, _ = METHODS[recipe.method]
    dispersion = None
    if recipe.dispersion is not None:
        regularizer = DISPERSIVE_LOSSES[recipe.dispersion](**recipe.dispersion_kwargs)
        dispersion = Dispersion(net, list(recipe.layers), regularizer, recipe.alpha)
    kwargs = (
        {"jvp": recipe.jvp, "flow_ratio": recipe.flow_ratio, "adaptive_p": recipe.adaptive_p}
        if recipe.method == "mf"
        else {}
    )
    return loss_cls(net, dispersion=dispersion, **kwargs)


def run(recipe: Recipe, out: Path, data_dir: Path, resume: bool = False) -> list[dict]:
    """Train and evaluate ``recipe``; returns the evaluation results (one dict per NFE)."""
    from dm1.data import RobomimicDataset
    from dm1.eval import evaluate

    torch.manual_seed(recipe.seed)
    out.mkdir(parents=True, exist_ok=True)
    path = demonstrations(recipe, data_dir)
    image_keys = [f"{c}_image" for c in recipe.cameras] if recipe.obs == "image" else []
    dataset = RobomimicDataset(
        path, image_keys=image_keys, horizon=recipe.horizon, obs_horizon=recipe.obs_horizon, split="train"
    )
    generator = torch.Generator().manual_seed(recipe.seed)
    buffer = dataset.replay_buffer(recipe.batch_size)
    buffer.set_rng(generator)
    spec = PolicySpec(
        horizon=recipe.horizon,
        action_dim=dataset.meta["action_dim"],
        obs_dim=dataset.meta["obs_dim"],
        obs_horizon=recipe.obs_horizon,
        sampler=METHODS[recipe.method][1],
        steps=recipe.nfe[0],
        width=recipe.width,
        depth=recipe.depth,
        cameras=list(recipe.cameras) if recipe.obs == "image" else [],
        image_size=recipe.image_size,
    )
    net = build_velocity_net(spec)
    config = TrainConfig(
        steps=recipe.train_steps,
        lr=recipe.lr,
        warmup_steps=recipe.warmup_steps,
        ema_decay=recipe.ema_decay,
        log_every=max(1, recipe.train_steps // 100),
        checkpoint_every=max(1, recipe.train_steps // 10),
        progress=True,
    )
    extra = {
        "policy_spec": spec.to_dict(),
        "normalizer": dataset.normalizer.state(),
        "meta": dataset.meta,
        "recipe": json.loads(json.dumps(dataclasses.asdict(recipe))),
    }
    trainer = Trainer(
        _objective(recipe, net),
        buffer.sample,
        config,
        out_dir=out,
        batch_generator=generator,
        extra_state=extra,
        resume=resume,
    )
    tic = time.perf_counter()
    trainer.run()
    print(
        f"trained {recipe.train_steps} steps in {time.perf_counter() - tic:.0f} s -> {trainer.checkpoint_path}"
    )
    policy = build_policy(spec, trainer.ema.module)
    results = []
    for i, nfe in enumerate(recipe.nfe):
        recorder = (
            _mcap_recorder(recipe, out, nfe, dataset.normalizer) if i == 0 and recipe.mcap_episodes else None
        )
        result = evaluate(
            policy,
            recipe.task,
            episodes=recipe.eval_episodes,
            num_envs=recipe.num_envs,
            steps=nfe,
            seed=recipe.seed,
            normalizer=dataset.normalizer,
            obs=recipe.obs,
            cameras=list(recipe.cameras) or None,
            image_size=recipe.image_size,
            obs_horizon=recipe.obs_horizon,
            act_steps=recipe.act_steps,
            horizon=recipe.eval_horizon,
            method=recipe.name,
            out=str(out / f"eval_nfe{nfe}.json"),
            episode_callback=recorder,
        )
        results.append(result.to_dict())
    print_table(recipe, results)
    return results


def _mcap_recorder(recipe: Recipe, out: Path, nfe: int, normalizer):
    from dm1.logging import EpisodeRecorder

    return EpisodeRecorder(
        out / "mcap",
        task=recipe.task,
        method=recipe.name,
        nfe=nfe,
        normalizer=normalizer,
        max_episodes=recipe.mcap_episodes,
        overwrite=True,  # a new run replaces the previous run's logs in the same --out
    )


def print_table(recipe: Recipe, results: Sequence[dict]) -> None:
    print(f"\n{recipe.name} on {recipe.task} ({recipe.eval_episodes} episodes per row)")
    print(f"{'NFE':>5} {'success':>8} {'95% CI':>15} {'return':>8} {'length':>8} {'latency ms':>11}")
    for r in results:
        lo, hi = r["success_ci95"]
        print(
            f"{r['steps']:>5} {r['success_rate']:>8.3f} {f'[{lo:.3f}, {hi:.3f}]':>15} {r['mean_return']:>8.2f}"
            f" {r['mean_length']:>8.1f} {r['latency_ms']:>11.2f}"
        )


def configure(recipe: Recipe, argv: Sequence[str] | None = None) -> tuple[Recipe, argparse.Namespace]:
    """``recipe`` with the command-line overrides of ``argv`` applied, and the parsed arguments."""
    args = _parser(recipe).parse_args(argv)
    return _apply_overrides(recipe, args), args


def main(recipe: Recipe, argv: Sequence[str] | None = None) -> list[dict]:
    """Command-line entry of a recipe file."""
    recipe, args = configure(recipe, argv)
    torch.set_num_threads(1)
    out = Path(args.out) if args.out else Path("runs") / f"{recipe.name}_{recipe.task}"
    return run(recipe, out, Path(args.data_dir), resume=args.resume)
