"""Shared runner behind ``recipes/*.py``: demonstrations -> training -> evaluation per NFE -> MCAP -> table.

A recipe file is a :class:`Recipe` (plain configuration) and ``main(RECIPE)``. ``main`` parses the
command-line overrides (``--task --alpha --nfe --train-steps --chunk-len --quick --data --out ...``) and runs:

1. demonstrations: ``--data PATH`` (a robomimic HDF5 file of the task), or
   ``<data-dir>/<task>_<obs>_<demos>.hdf5``, generated with :mod:`dm1.experts` if missing;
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
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import torch

from dm1.cli_types import at_least, task_name, weight
from dm1.data.errors import DatasetError
from dm1.losses import OBJECTIVES, REGULARIZERS, Dispersion, check_objective_options
from dm1.nn import PolicySpec, build_policy, build_velocity_net
from dm1.tasks import get_task
from dm1.train import TrainConfig, Trainer
from dm1.train.trainer import CHECKPOINT_NAME

__all__ = [
    "QUICK_IMAGE",
    "QUICK_LOW_DIM",
    "RESUMABLE_CHANGES",
    "Recipe",
    "RecipeError",
    "check_resume",
    "configure",
    "eval_paths",
    "load_dataset",
    "main",
    "objective",
    "policy_spec",
    "run",
    "run_or_collect",
    "train",
    "train_config",
]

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
        task, method (a key of :data:`dm1.losses.OBJECTIVES`: ``"mf"``, ``"sc"``, ``"rf"``; its objective
            names the policy's sampler), objective_kwargs (options of that objective, e.g.
            ``{"jvp": "fused"}`` for MeanFlow; :func:`dm1.losses.objective_options` lists them with their
            defaults), dispersion (a key of :data:`dm1.losses.REGULARIZERS` or ``None``), alpha (its
            weight), dispersion_kwargs, layers (hooked layer names).
        obs (``"low_dim"``/``"image"``), cameras, image_size.
        demos: number of demonstrations; split: the file's mask trained on (``"train"``) or ``None``
            for every demo. chunk_len (actions per chunk), act_steps (``None``: the whole chunk), obs_horizon.
        width, depth, activation, layer_norm, interval, time_dim, time_hidden, cond_hidden: the velocity
            network (:class:`~dm1.nn.PolicySpec`).
        train_steps, batch_size, lr, weight_decay, warmup_steps, min_lr_ratio (``1.0``: constant after
            warmup), grad_clip, ema_decay: optimisation (:class:`~dm1.train.TrainConfig`); keep_every: keep
            a checkpoint every this many steps under ``<out>/snapshots/`` (``None``: only the latest).
        nfe: step counts to evaluate. eval_episodes, max_episode_steps (episode limit in control steps;
            ``None``: the task's robomimic horizon), num_envs, mcap_episodes.
        seed: training seed (weights, batches, noise). demo_seed: seed of the scripted demonstrations
            (the same data for every training seed). eval_seed: evaluation seed (:mod:`dm1.eval.seeds`);
            the default 100 is none of the training seeds, so evaluation scenes are not tied to them and
            are the same for every training seed.
        quick: field overrides applied by ``--quick``.
    """

    name: str
    task: str = "lift"
    method: str = "mf"
    objective_kwargs: dict = field(default_factory=dict)
    dispersion: str | None = None
    alpha: float = 0.5
    dispersion_kwargs: dict = field(default_factory=dict)
    layers: tuple[str, ...] = ("time_embed", "interval_embed", "cond_embed")
    obs: str = "low_dim"
    cameras: tuple[str, ...] = ()
    image_size: int = 84
    demos: int = 200
    split: str | None = None
    chunk_len: int = 4
    act_steps: int | None = None
    obs_horizon: int = 1
    train_steps: int = 30_000
    batch_size: int = 256
    lr: float = 3e-4
    weight_decay: float = 0.01
    warmup_steps: int = 0
    min_lr_ratio: float = 1.0
    grad_clip: float | None = None
    width: int = 256
    depth: int = 3
    activation: str = "silu"
    layer_norm: bool = True
    interval: str = "length"
    time_dim: int = 64
    time_hidden: int | None = 128
    cond_hidden: int | None = 128
    ema_decay: float = 0.999
    keep_every: int | None = None
    nfe: tuple[int, ...] = (1, 2, 5)
    eval_episodes: int = 50
    max_episode_steps: int | None = None
    num_envs: int = 2
    seed: int = 0
    demo_seed: int = 0
    eval_seed: int = 100
    mcap_episodes: int = 2
    quick: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        """Every field checked here, so that a bad configuration fails before any work is done."""
        check_objective_options(self.method, self.objective_kwargs)  # also: an unknown method
        for name, value in self.objective_kwargs.items():
            if not isinstance(value, (str, int, float, bool, type(None), list, tuple)):
                raise ValueError(
                    f"objective_kwargs[{name!r}] must be a plain value (stored in the checkpoint), "
                    f"got {type(value).__name__}"
                )
        if self.dispersion is not None and self.dispersion not in REGULARIZERS:
            raise ValueError(f"unknown dispersion {self.dispersion!r}; choose from {sorted(REGULARIZERS)}")
        try:
            get_task(self.task)
        except KeyError as err:
            raise ValueError(err.args[0]) from None
        if self.obs not in ("low_dim", "image"):
            raise ValueError(f"obs must be 'low_dim' or 'image', got {self.obs!r}")
        if self.split not in (None, "train", "valid"):
            raise ValueError(f"split must be None, 'train' or 'valid', got {self.split!r}")
        if not (math.isfinite(self.alpha) and self.alpha >= 0):
            raise ValueError(f"alpha must be finite and >= 0, got {self.alpha}")
        for name in (
            "demos",
            "chunk_len",
            "obs_horizon",
            "train_steps",
            "batch_size",
            "eval_episodes",
            "num_envs",
        ):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not self.nfe or any(k < 1 for k in self.nfe):
            raise ValueError(f"nfe must be one or more step counts >= 1, got {self.nfe}")
        if self.keep_every is not None and self.keep_every < 1:
            raise ValueError(f"keep_every must be >= 1 or None, got {self.keep_every}")
        if not self.lr > 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")
        if self.act_steps is not None and not 1 <= self.act_steps <= self.chunk_len:
            raise ValueError(f"act_steps must be in [1, chunk_len={self.chunk_len}], got {self.act_steps}")


#: recipe fields a ``--resume`` may change: they act after training (evaluation, logs) or extend it
RESUMABLE_CHANGES = frozenset(
    {
        "train_steps",
        "keep_every",
        "nfe",
        "eval_episodes",
        "max_episode_steps",
        "num_envs",
        "eval_seed",
        "mcap_episodes",
        "quick",
    }
)


class RecipeError(ValueError):
    """A recipe cannot run as asked (a ``--resume`` that does not match its checkpoint, ...)."""


def _parser(recipe: Recipe) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=f"dm1 recipe {recipe.name}: {recipe.method} on {recipe.task}")
    p.add_argument("--task", type=task_name, default=None, help=f"task (default {recipe.task})")
    p.add_argument("--alpha", type=weight, default=None, help=f"dispersion weight (default {recipe.alpha})")
    p.add_argument(
        "--nfe", type=at_least(1), nargs="+", default=None, help=f"NFE to evaluate (default {recipe.nfe})"
    )
    p.add_argument(
        "--train-steps",
        type=at_least(1),
        default=None,
        help=f"gradient steps (default {recipe.train_steps})",
    )
    p.add_argument("--demos", type=at_least(1), default=None, help=f"demonstrations (default {recipe.demos})")
    p.add_argument(
        "--chunk-len",
        type=at_least(1),
        default=None,
        help=f"action chunk length (default {recipe.chunk_len})",
    )
    p.add_argument(
        "--act-steps",
        type=at_least(1),
        default=None,
        help="actions executed per chunk (default: the whole chunk)",
    )
    p.add_argument(
        "--eval-episodes",
        type=at_least(1),
        default=None,
        help=f"episodes per NFE (default {recipe.eval_episodes})",
    )
    p.add_argument(
        "--num-envs", type=at_least(1), default=None, help=f"parallel eval envs (default {recipe.num_envs})"
    )
    p.add_argument("--seed", type=at_least(0), default=None, help=f"training seed (default {recipe.seed})")
    p.add_argument(
        "--eval-seed", type=at_least(0), default=None, help=f"evaluation seed (default {recipe.eval_seed})"
    )
    p.add_argument(
        "--keep-every",
        type=at_least(1),
        default=None,
        help="keep a checkpoint every N steps in <out>/snapshots/",
    )
    p.add_argument("--quick", action="store_true", help=f"small CPU budget: {recipe.quick}")
    p.add_argument("--out", default=None, help="output folder (default runs/<name>_<task>)")
    p.add_argument("--data-dir", default="data", help="demonstration cache (default data/)")
    p.add_argument(
        "--data",
        default=None,
        metavar="PATH",
        help="train on this robomimic HDF5 file (all its demos) instead of generating demonstrations",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue from <out>/checkpoint.pt (an error if it is missing or from another configuration)",
    )
    p.add_argument(
        "--init-from",
        default=None,
        metavar="CHECKPOINT",
        help="start a new run from the weights of CHECKPOINT (fresh optimizer, step 0; any configuration)",
    )
    return p


def _apply_overrides(recipe: Recipe, args: argparse.Namespace) -> Recipe:
    if args.quick:
        recipe = replace(recipe, **recipe.quick)
    overrides = {
        "task": args.task,
        "alpha": args.alpha,
        "nfe": tuple(args.nfe) if args.nfe else None,
        "train_steps": args.train_steps,
        "demos": args.demos,
        "chunk_len": args.chunk_len,
        "act_steps": args.act_steps,
        "eval_episodes": args.eval_episodes,
        "num_envs": args.num_envs,
        "seed": args.seed,
        "eval_seed": args.eval_seed,
        "keep_every": args.keep_every,
    }
    return replace(recipe, **{k: v for k, v in overrides.items() if v is not None})


def demonstrations(recipe: Recipe, data_dir: Path) -> Path:
    """The recipe's demonstration file, generated with the scripted expert if it does not exist."""
    suffix = f"_seed{recipe.demo_seed}" if recipe.demo_seed else ""
    path = data_dir / f"{recipe.task}_{recipe.obs}_{recipe.demos}{suffix}.hdf5"
    if not path.exists():
        from dm1.experts import CollectSpec, collect

        spec = CollectSpec(recipe.task, recipe.obs, tuple(recipe.cameras), recipe.image_size)
        print(f"generating {recipe.demos} {recipe.task} demonstrations -> {path}")
        collect(spec, recipe.demos, path, seed=recipe.demo_seed, workers=min(2, recipe.demos))
    return path


def objective(recipe: Recipe, net):
    """The recipe's loss module (with its dispersion, if any) over ``net``."""
    dispersion = None
    if recipe.dispersion is not None:
        regularizer = REGULARIZERS[recipe.dispersion](**recipe.dispersion_kwargs)
        dispersion = Dispersion(net, list(recipe.layers), regularizer, recipe.alpha)
    return OBJECTIVES[recipe.method](net, dispersion=dispersion, **recipe.objective_kwargs)


def load_dataset(recipe: Recipe, path: Path):
    """The recipe's :class:`~dm1.data.RobomimicDataset` over the demonstration file ``path``."""
    from dm1.data import DatasetError, RobomimicDataset
    from dm1.data.dataset import task_for_env

    image_keys = [f"{c}_image" for c in recipe.cameras] if recipe.obs == "image" else []
    dataset = RobomimicDataset(
        path,
        image_keys=image_keys,
        chunk_len=recipe.chunk_len,
        obs_horizon=recipe.obs_horizon,
        split=recipe.split,
    )
    found = task_for_env(dataset.meta["env_name"])
    if found != recipe.task:
        raise DatasetError(
            f"{path}: demonstrations of env {dataset.meta['env_name']!r} (task {found!r}), but the recipe's "
            f"task is {recipe.task!r}" + (f" (to train on them: --task {found})" if found else "")
        )
    return dataset


def policy_spec(recipe: Recipe, meta: dict) -> PolicySpec:
    """The recipe's policy contract, network and sampler for a dataset with ``meta`` (``obs_dim``,
    ``action_dim`` and, when given, ``obs_keys``)."""
    return PolicySpec(
        chunk_len=recipe.chunk_len,
        action_dim=meta["action_dim"],
        obs_dim=meta["obs_dim"],
        obs_horizon=recipe.obs_horizon,
        obs_keys=tuple(meta.get("obs_keys", ())),
        cameras=tuple(recipe.cameras) if recipe.obs == "image" else (),
        image_size=recipe.image_size,
        act_steps=recipe.act_steps,
        task=recipe.task,
        method=recipe.name,
        sampler=OBJECTIVES[recipe.method].default_sampler,
        nfe=recipe.nfe[0],
        width=recipe.width,
        depth=recipe.depth,
        activation=recipe.activation,
        layer_norm=recipe.layer_norm,
        interval=recipe.interval,
        time_dim=recipe.time_dim,
        time_hidden=recipe.time_hidden,
        cond_hidden=recipe.cond_hidden,
    )


def train_config(recipe: Recipe, progress: bool = True) -> TrainConfig:
    """The recipe's optimisation settings (logs 100 rows, checkpoints every 10% of the run)."""
    return TrainConfig(
        train_steps=recipe.train_steps,
        lr=recipe.lr,
        weight_decay=recipe.weight_decay,
        warmup_steps=recipe.warmup_steps,
        min_lr_ratio=recipe.min_lr_ratio,
        grad_clip=recipe.grad_clip,
        ema_decay=recipe.ema_decay,
        log_every=max(1, recipe.train_steps // 100),
        checkpoint_every=max(1, recipe.train_steps // 10),
        keep_every=recipe.keep_every,
        progress=progress,
    )


def train(
    recipe: Recipe,
    dataset,
    out: Path | None = None,
    resume: bool = False,
    progress: bool = True,
    init_from: Path | None = None,
) -> tuple[Trainer, PolicySpec]:
    """Train ``recipe``'s objective on ``dataset`` (seeded by ``recipe.seed``); checkpoints and logs go to
    ``out`` (``None``: nothing is written). Returns the finished trainer and the policy spec.

    ``resume``: continue ``out``'s checkpoint, refused if it was trained on other data (the dataset's
    :meth:`~dm1.data.RobomimicDataset.fingerprint`). ``init_from``: start a new run from the weights of
    another checkpoint (any configuration whose network they fit), with a fresh optimizer and step 0.
    """
    if resume and init_from is not None:
        raise RecipeError(
            "resume and init_from exclude each other: resume continues a run, init_from starts one"
        )
    torch.manual_seed(recipe.seed)
    generator = torch.Generator().manual_seed(recipe.seed)
    buffer = dataset.replay_buffer(recipe.batch_size)
    buffer.set_rng(generator)
    spec = policy_spec(recipe, dataset.meta)
    net = build_velocity_net(spec)
    extra = {
        "policy_spec": spec.to_dict(),
        "normalizer": dataset.normalizer.state(),
        "recipe": json.loads(json.dumps(dataclasses.asdict(recipe))),
        "data": dataset.fingerprint(),
        "init_from": str(init_from) if init_from is not None else None,
    }
    if resume and out is not None:
        _check_same_run(out / CHECKPOINT_NAME, extra)
    trainer = Trainer(
        objective(recipe, net),
        buffer.sample,
        train_config(recipe, progress),
        out_dir=out,
        batch_generator=generator,
        extra_state=extra,
        resume=resume,
    )
    if init_from is not None:
        trainer.load_weights(init_from)
    trainer.run()
    return trainer, spec


def check_resume(recipe: Recipe, out: Path) -> None:
    """Raise :class:`RecipeError` unless ``out`` holds a checkpoint of the same configuration as ``recipe``
    (fields outside :data:`RESUMABLE_CHANGES`), naming the differing fields and both values."""
    from dm1.train import load_checkpoint

    path = out / CHECKPOINT_NAME
    if not path.exists():
        raise RecipeError(f"--resume: no checkpoint {path} (leave out --resume to start fresh)")
    stored = load_checkpoint(path, required=("extra",))["extra"].get("recipe")
    if not isinstance(stored, dict):
        raise RecipeError(f"--resume: {path} stores no recipe configuration")
    asked = json.loads(json.dumps(dataclasses.asdict(recipe)))
    differ = [
        f"{name}: checkpoint {stored.get(name)!r}, asked {value!r}"
        for name, value in asked.items()
        if name not in RESUMABLE_CHANGES and stored.get(name) != value
    ]
    if differ:
        raise RecipeError(
            f"--resume: {path} was trained with another configuration ({'; '.join(differ)}); "
            "use another --out, or the same settings"
        )


def _check_same_run(checkpoint: Path, extra: dict) -> None:
    """:class:`RecipeError` unless ``checkpoint`` was trained on the same data (fingerprint) and stores the
    same policy spec and normaliser as this run computes afresh, so that a damaged entry
    is refused rather than copied into every later checkpoint."""
    from dm1.train import load_checkpoint

    if not checkpoint.exists():
        return
    stored = load_checkpoint(checkpoint, required=("extra",))["extra"]
    if not isinstance(stored, dict) or stored.get("data") != extra["data"]:
        found = stored.get("data") if isinstance(stored, dict) else None
        raise RecipeError(
            f"--resume: {checkpoint} was trained on other demonstrations (checkpoint: {found}, now: "
            f"{extra['data']}); use another --out, or the same file"
        )

    def comparable(entries: dict) -> dict:  # the default NFE may change on resume (RESUMABLE_CHANGES)
        spec = entries.get("policy_spec")
        spec = {k: v for k, v in spec.items() if k != "nfe"} if isinstance(spec, dict) else spec
        return {"policy_spec": spec, "normalizer": entries.get("normalizer")}

    now, then = comparable(extra), comparable(stored)
    differ = [key for key in now if not _same(then[key], now[key])]
    if differ:
        raise RecipeError(
            f"--resume: {checkpoint} stores a {', '.join(differ)} that differs from the one this configuration "
            "and data give (a damaged or edited checkpoint); use another --out"
        )


def _same(a, b) -> bool:
    """Equality of nested plain values and tensors."""
    if isinstance(a, torch.Tensor) or isinstance(b, torch.Tensor):
        return isinstance(a, torch.Tensor) and isinstance(b, torch.Tensor) and torch.equal(a, b)
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def run(
    recipe: Recipe,
    out: Path,
    data_dir: Path,
    resume: bool = False,
    init_from: Path | None = None,
    data: Path | None = None,
) -> list[dict]:
    """Train and evaluate ``recipe``; returns the evaluation results (one dict per NFE).

    ``resume``: continue from ``out``'s checkpoint, which must exist and match (:func:`check_resume`).
    ``init_from``: start from another checkpoint's weights (:func:`train`). ``data``: a robomimic HDF5
    file of the recipe's task to train on (every demo, or its ``recipe.split`` mask), instead of the
    scripted demonstrations cached in ``data_dir``.
    """
    from dm1.eval import LoadedPolicy

    if resume:
        check_resume(recipe, out)
    out.mkdir(parents=True, exist_ok=True)
    dataset = load_dataset(recipe, data if data is not None else demonstrations(recipe, data_dir))
    tic = time.perf_counter()
    trainer, spec = train(recipe, dataset, out, resume=resume, init_from=init_from)
    print(
        f"trained {recipe.train_steps} steps in {time.perf_counter() - tic:.0f} s -> {trainer.checkpoint_path}"
    )
    loaded = LoadedPolicy(build_policy(spec, trainer.ema.module), spec, dataset.normalizer)
    results = []
    for i, nfe in enumerate(recipe.nfe):
        recorder = (
            _mcap_recorder(recipe, out, nfe, dataset.normalizer) if i == 0 and recipe.mcap_episodes else None
        )
        result = loaded.evaluate(
            episodes=recipe.eval_episodes,
            num_envs=recipe.num_envs,
            nfe=nfe,
            seed=recipe.eval_seed,
            max_episode_steps=recipe.max_episode_steps,
            out=str(out / f"eval_nfe{nfe}.json"),
            episode_callback=recorder,
            progress=True,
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


def eval_paths(recipe: Recipe, out: Path) -> list[Path]:
    """The evaluation JSON a run of ``recipe`` into ``out`` writes for each NFE."""
    return [out / f"eval_nfe{nfe}.json" for nfe in recipe.nfe]


def run_or_collect(recipe: Recipe, out: Path, data_dir: Path, resume: bool = False) -> list[dict]:
    """:func:`run`, unless ``out`` already holds an evaluation for every NFE: then those results."""
    from dm1.eval import read_result

    paths = eval_paths(recipe, out)
    if all(path.exists() for path in paths):
        return [read_result(path) for path in paths]
    return run(recipe, out, data_dir, resume=resume)


def print_table(recipe: Recipe, results: Sequence[dict]) -> None:
    print(f"\n{recipe.name} on {recipe.task} ({recipe.eval_episodes} episodes per row)")
    print(f"{'NFE':>5} {'success':>8} {'95% CI':>15} {'return':>8} {'length':>8} {'latency ms':>11}")
    for r in results:
        lo, hi = r["success_ci95"]
        print(
            f"{r['nfe']:>5} {r['success_rate']:>8.3f} {f'[{lo:.3f}, {hi:.3f}]':>15} {r['mean_return']:>8.2f}"
            f" {r['mean_length']:>8.1f} {r['latency_ms']:>11.2f}"
        )


def configure(recipe: Recipe, argv: Sequence[str] | None = None) -> tuple[Recipe, argparse.Namespace]:
    """``recipe`` with the command-line overrides of ``argv`` applied, and the parsed arguments."""
    parser = _parser(recipe)
    args = parser.parse_args(argv)
    if args.alpha is not None and recipe.dispersion is None:
        parser.error(f"--alpha: recipe {recipe.name!r} has no dispersion to weigh")
    if args.resume and args.init_from:
        parser.error("--resume continues a run, --init-from starts one from other weights: give one")
    if args.init_from and not Path(args.init_from).is_file():
        parser.error(f"--init-from: no checkpoint file {args.init_from}")
    if args.data is not None:
        if not Path(args.data).is_file():
            parser.error(f"--data: no file {args.data}")
        if args.demos is not None:
            parser.error("--data trains on every demo of the file: leave out --demos")
    try:
        return _apply_overrides(recipe, args), args
    except ValueError as err:
        parser.error(str(err))


def main(recipe: Recipe, argv: Sequence[str] | None = None) -> list[dict]:
    """Command-line entry of a recipe file."""
    recipe, args = configure(recipe, argv)
    torch.set_num_threads(1)
    out = Path(args.out) if args.out else Path("runs") / f"{recipe.name}_{recipe.task}"
    init_from = Path(args.init_from) if args.init_from else None
    data = Path(args.data) if args.data else None
    try:
        return run(recipe, out, Path(args.data_dir), resume=args.resume, init_from=init_from, data=data)
    except (RecipeError, DatasetError) as err:
        raise SystemExit(f"error: {err}") from None
