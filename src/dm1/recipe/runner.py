"""The stages a recipe runs: demonstrations -> training -> evaluation per NFE -> MCAP -> table.

1. demonstrations: ``--data PATH`` (a robomimic HDF5 file of the task), or
   ``<data-dir>/<task>_low_dim_<demos>.hdf5``, generated with :mod:`dm1.experts` if missing; image
   recipes add ``<data-dir>/<task>_image_<demos>_<cameras>_<size>px.hdf5``, that file with the cameras
   rendered from its recorded states (:mod:`dm1.data.render_demos`), made once;
2. training: the recipe's objective on a :class:`~dm1.data.RobomimicDataset` replay buffer with
   :class:`~dm1.train.Trainer` (checkpoints and ``train_log.csv`` under ``--out``; ``--resume``);
3. evaluation of the EMA policy at each NFE (``eval_nfe<K>.json``), built from the policy's spec, MCAP
   logs of the first episodes of the first NFE (``mcap/``), and a printed table.

Everything a run writes goes under ``--out`` (demonstrations go to the shared ``--data-dir`` cache).
"""

from __future__ import annotations

import copy
import json
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import torch

from dm1.cli.types import default_device, torch_threads
from dm1.envs.robosuite_import import resolve_cameras
from dm1.losses import OBJECTIVES, REGULARIZERS, Dispersion
from dm1.nn import PolicySpec, build_policy, build_velocity_net
from dm1.recipe.config import Recipe
from dm1.recipe.resume import RecipeError, check_resume, check_same_run
from dm1.tasks import get_task
from dm1.train import LogConfig, Trainer
from dm1.train.trainer import CHECKPOINT_NAME
from dm1.utils.atomic import check_writable
from dm1.utils.distributed import DistributedContext
from dm1.utils.output_lock import lock_output

__all__ = [
    "demonstrations",
    "eval_paths",
    "load_dataset",
    "log_config",
    "objective",
    "policy_spec",
    "print_table",
    "run",
    "run_or_collect",
    "train_policy",
]


def demonstrations(recipe: Recipe, data_dir: Path) -> Path:
    """The recipe's demonstration file, generated with the scripted expert if it does not exist (and for
    an image recipe, its cameras rendered into a copy of the low-dim file, :mod:`dm1.data.render_demos`)."""
    data = recipe.data
    suffix = f"_seed{data.demo_seed}" if data.demo_seed else ""
    suffix += f"_noise{data.demo_action_noise:g}" if data.demo_action_noise else ""
    low_dim = data_dir / f"{recipe.task}_low_dim_{data.demos}{suffix}.hdf5"
    path = low_dim
    if data.obs == "image":
        cameras = resolve_cameras(get_task(recipe.task), "image", data.cameras)
        path = (
            data_dir
            / f"{recipe.task}_image_{data.demos}{suffix}_{'+'.join(cameras)}_{data.image_size}px.hdf5"
        )
    if not path.exists():
        check_writable(data_dir, "demonstrations (--data-dir)")  # before the collection, not after it
    if not low_dim.exists():
        from dm1.experts import CollectSpec, ExpertConfig, collect

        spec = CollectSpec(recipe.task, config=ExpertConfig(action_noise=data.demo_action_noise))
        print(f"generating {data.demos} {recipe.task} demonstrations -> {low_dim}")
        collect(spec, data.demos, low_dim, seed=data.demo_seed, workers=min(2, data.demos))
    if not path.exists():
        from dm1.data.render_demos import render_demos

        print(f"rendering {', '.join(cameras)} at {data.image_size} px from the states -> {path}")
        render_demos(low_dim, path, cameras, data.image_size, workers=min(2, data.demos))
    return path


def objective(recipe: Recipe, net):
    """The recipe's loss module (with its dispersion, if any) over ``net``."""
    dispersion = None
    if recipe.objective.dispersion is not None:
        regularizer = REGULARIZERS[recipe.objective.dispersion](**recipe.objective.dispersion_kwargs)
        dispersion = Dispersion(
            net,
            list(recipe.objective.layers),
            regularizer,
            recipe.objective.alpha,
            max_rows=recipe.objective.dispersion_rows,
        )
    return OBJECTIVES[recipe.objective.objective](net, dispersion=dispersion, **recipe.objective.options)


def check_demonstrations(
    path: Path,
    task: str,
    obs: str = "low_dim",
    allow_outside_links: bool = False,
    cameras: Sequence[str] = (),
    image_size: int | None = None,
) -> None:
    """:class:`~dm1.data.DatasetError` naming ``path`` unless it holds demonstrations of ``task`` (its
    ``env_args`` name the task's env) whose low-dim observations in mode ``obs`` have the task env's size
    (:meth:`~dm1.tasks.TaskSpec.observation_dim`), whose ``cameras`` are uint8 ``[N, S, S, 3]``
    frames of side ``image_size`` (the policy's input), and that nothing it holds points outside it
    (unless ``allow_outside_links``). Reads the header and the first demo's low-dim arrays only: the
    frames' shapes come from the file's (or the videos') headers, no pixel is read or decoded."""
    from dm1.data import DatasetError
    from dm1.data.dataset import task_for_env
    from dm1.data.robomimic_file import file_obs_key, open_demonstrations

    spec = get_task(task)
    image_keys = [f"{camera}_image" for camera in cameras]
    with open_demonstrations(path, allow_outside_links) as file:
        found = task_for_env(file.env_name)
        if found != task:
            raise DatasetError(
                f"{path}: demonstrations of env {file.env_name!r} (task {found!r}), but the recipe's "
                f"task is {task!r}" + (f" (to train on them: --task {found})" if found else "")
            )
        first = file.demo_names[0]
        demo = file.read_demo(first, [file_obs_key(k) for k in spec.observation_keys(obs)])
        frame_shapes = file.image_shapes(first, image_keys)
    if demo.actions.shape[1] != spec.action_dim:
        raise DatasetError(
            f"{path}: actions of {demo.actions.shape[1]} values, but the {task} env takes {spec.action_dim} "
            f"({len(spec.robots)} arm(s) x 7): a policy trained on them could not be evaluated"
        )
    sizes = {key: array.shape[1] for key, array in demo.low_dim.items()}
    if sum(sizes.values()) != spec.observation_dim(obs):
        raise DatasetError(
            f"{path}: low-dim observations of {sum(sizes.values())} features ({sizes}), but the {task} "
            f"env observes {spec.observation_dim(obs)}: a policy trained on them could not be evaluated"
        )
    for key, shape in frame_shapes.items():
        if image_size is not None and shape != (image_size, image_size, 3):
            raise DatasetError(
                f"{path}: 'data/{first}/obs/{key}' holds frames [N, {', '.join(map(str, shape))}], but "
                f"the policy takes [N, {image_size}, {image_size}, 3] (--image-size {shape[0]} trains "
                "on them as they are)"
            )


def load_dataset(recipe: Recipe, path: Path, allow_outside_links: bool = False):
    """The recipe's :class:`~dm1.data.RobomimicDataset` over the demonstration file ``path``, after
    :func:`check_demonstrations`."""
    from dm1.data import RobomimicDataset

    obs = recipe.data.obs
    cameras = recipe.data.cameras if obs == "image" else ()
    check_demonstrations(path, recipe.task, obs, allow_outside_links, cameras, recipe.data.image_size)
    image_keys = [f"{c}_image" for c in cameras]
    return RobomimicDataset(
        path,
        obs_keys=get_task(recipe.task).observation_keys(obs),
        image_keys=image_keys,
        chunk_len=recipe.data.chunk_len,
        obs_horizon=recipe.data.obs_horizon,
        split=recipe.data.split,
        allow_outside_links=allow_outside_links,
    )


def policy_spec(recipe: Recipe, meta: dict) -> PolicySpec:
    """The recipe's policy contract, network and sampler for a dataset with ``meta`` (``obs_dim``,
    ``action_dim`` and, when given, ``obs_keys``); the network is the recipe's ``policy`` (:class:`~dm1.nn.VelocityNetConfig`)."""
    data = recipe.data
    return PolicySpec(
        chunk_len=data.chunk_len,
        action_dim=meta["action_dim"],
        obs_dim=meta["obs_dim"],
        obs_horizon=data.obs_horizon,
        obs_keys=tuple(meta.get("obs_keys", ())),
        cameras=tuple(data.cameras) if data.obs == "image" else (),
        image_size=data.image_size,
        task=recipe.task,
        method=recipe.name,
        sampler=OBJECTIVES[recipe.objective.objective].default_sampler,
        sampler_options=OBJECTIVES[recipe.objective.objective].sampler_options(recipe.objective.options),
        nfe=recipe.evaluation.nfe[0],
        act_steps=recipe.evaluation.act_steps,
        net=recipe.policy,
    )


def log_config(recipe: Recipe, progress: bool = True) -> LogConfig:
    """A recipe run's logging: 100 log rows, a checkpoint every 10% of the run and at least every 5 minutes
    (:class:`~dm1.train.LogConfig`'s ``checkpoint_minutes``)."""
    steps = recipe.training.train_steps
    return LogConfig(log_every=max(1, steps // 100), checkpoint_every=max(1, steps // 10), progress=progress)


def train_policy(
    recipe: Recipe,
    dataset,
    out: Path | None = None,
    resume: bool = False,
    progress: bool = True,
    init_from: Path | None = None,
    device: str = "cpu",
    distributed: DistributedContext | None = None,
) -> tuple[Trainer, PolicySpec]:
    """Train ``recipe``'s objective on ``dataset`` (seeded by ``recipe.training.seed``); checkpoints and logs go to
    ``out`` (``None``: nothing is written). Returns the finished trainer and the policy spec.

    ``resume``: continue ``out``'s checkpoint, refused if it was trained on other data (the dataset's
    :meth:`~dm1.data.RobomimicDataset.fingerprint`). ``init_from``: start a new run from the weights of
    another checkpoint (any configuration whose network they fit), with a fresh optimizer and step 0.
    ``device``: where the network trains. The demonstrations' step tensors are moved there once and
    every batch is gathered there (only the sampled indices cross from the host each step).
    ``distributed``: with several processes (``torchrun``) each rank draws ``batch_size / world_size``
    rows per step from its own generator (seed ``seed + rank``), so the global batch is the recipe's;
    rank 0 writes (:class:`~dm1.train.Trainer`).
    """
    from dm1.data import ObservationNoise

    distributed = distributed if distributed is not None else DistributedContext()
    if resume and init_from is not None:
        raise RecipeError(
            "resume and init_from exclude each other: resume continues a run, init_from starts one"
        )
    rank_seed = recipe.training.seed + distributed.rank
    torch.manual_seed(rank_seed)
    generator = torch.Generator().manual_seed(rank_seed)
    shard = distributed.shard(recipe.training.batch_size)
    buffer = dataset.replay_buffer(shard.stop - shard.start, device=device)  # batches gathered on the device
    buffer.set_rng(generator)
    noise = ObservationNoise(recipe.data.obs_noise)  # torch's RNG on the device: checkpointed by the trainer
    spec = policy_spec(recipe, dataset.meta)
    net = build_velocity_net(spec)
    extra = {
        "policy_spec": spec.to_dict(),
        "normalizer": dataset.normalizer.state(),
        "recipe": json.loads(json.dumps(recipe.flat())),
        "data": dataset.fingerprint(),
        "init_from": str(init_from) if init_from is not None else None,
    }
    if resume and out is not None:
        check_same_run(out / CHECKPOINT_NAME, extra)
    trainer = Trainer(
        objective(recipe, net),
        (lambda: noise(buffer.sample())) if recipe.data.obs_noise else buffer.sample,
        recipe.training,
        log=log_config(recipe, progress),
        out_dir=out,
        batch_generator=generator,
        extra_state=extra,
        resume=resume,
        device=device,
        distributed=distributed,
    )
    if init_from is not None:
        trainer.load_weights(init_from)
    trainer.run()
    return trainer, spec


def run(
    recipe: Recipe,
    out: Path,
    data_dir: Path,
    resume: bool = False,
    init_from: Path | None = None,
    data: Path | None = None,
    device: str | None = None,
    overwrite: bool = False,
    allow_outside_links: bool = False,
) -> list[dict]:
    """Train and evaluate ``recipe``; returns the evaluation results (one dict per NFE).

    ``resume``: continue from ``out``'s checkpoint, which must exist and match (:func:`check_resume`).
    Without it, an ``out`` that holds a checkpoint is refused before any work (a finished or running
    run is not overwritten) unless ``overwrite``; ``out`` must be writable, and no other command may be
    writing it (:func:`~dm1.utils.output_lock.lock_output`: a second run on the same ``out`` fails at once).
    ``init_from``: start from another checkpoint's weights (:func:`train_policy`). ``data``: a robomimic HDF5
    file of the recipe's task to train on (every demo, or its ``recipe.data.split`` mask), instead of the
    scripted demonstrations cached in ``data_dir``. ``device``: where training runs (default: CUDA when
    available, else the CPU); evaluation always runs the policy on the CPU beside its envs.
    ``allow_outside_links``: read a ``data`` file's external links and virtual datasets, or a folder's
    symbolic links out (refused by default: :class:`~dm1.data.robomimic_file.RobomimicFile`).
    """
    from dm1.eval import LoadedPolicy, evaluate
    from dm1.rollout_log import EpisodeRecorder

    with lock_output(out, "run", enabled=DistributedContext.rank_from_env() == 0):
        if resume:
            check_resume(recipe, out)
        elif not overwrite and (out / CHECKPOINT_NAME).exists():
            raise RecipeError(
                f"{out} holds a run's checkpoint ({out / CHECKPOINT_NAME}): --resume continues it, --overwrite "
                "replaces it; or choose another --out"
            )
        distributed = DistributedContext.from_env()
        check_writable(out, "run")
        if data is None and distributed.is_main:  # rank 0 generates missing demonstrations...
            data = demonstrations(recipe, data_dir)
        distributed.barrier()
        if data is None:  # ...the others then find them
            data = demonstrations(recipe, data_dir)
        dataset = load_dataset(recipe, data, allow_outside_links)
        tic = time.perf_counter()
        device = default_device() if device is None else device
        if distributed.world_size > 1 and torch.device(device).type == "cuda":
            device = f"cuda:{distributed.local_rank}"
        trainer, spec = train_policy(
            recipe, dataset, out, resume=resume, init_from=init_from, device=device, distributed=distributed
        )
        if distributed.is_main:
            print(
                f"trained {recipe.training.train_steps} steps in {time.perf_counter() - tic:.0f} s -> {trainer.checkpoint_path}"
            )
        net = trainer.ema.module if trainer.device.type == "cpu" else copy.deepcopy(trainer.ema.module).cpu()
        loaded = LoadedPolicy(build_policy(spec, net), spec, dataset.normalizer)
        setup = recipe.evaluation.setup(loaded)
        results = []
        try:
            for i, ((sampler, nfe), path) in enumerate(
                zip(recipe.eval_rows(), eval_paths(recipe, out), strict=True)
            ):
                row = replace(setup, nfe=nfe, sampler=sampler)
                recorder = (
                    EpisodeRecorder.for_setup(out / "mcap", row, recipe.evaluation.mcap_episodes)
                    if i == 0 and recipe.evaluation.mcap_episodes and distributed.is_main
                    else None
                )
                with torch_threads(1):  # a batch-1 policy call is fastest on one thread; workers use one too
                    result = evaluate(
                        loaded.policy,
                        row,
                        out=path,
                        episode_callback=recorder,
                        progress=True,
                        distributed=distributed,  # the envs are shared among the ranks; rank 0 writes
                    )
                results.append(result.to_dict())
        finally:
            distributed.close()
        if not distributed.is_main:
            return []
        print_table(recipe, results)
        return results


def eval_paths(recipe: Recipe, out: Path) -> list[Path]:
    """The evaluation JSON a run of ``recipe`` into ``out`` writes for each row of
    :meth:`~dm1.recipe.Recipe.eval_rows`: ``eval_nfe<K>.json`` with the objective's own sampler,
    ``eval_<sampler>_nfe<K>.json`` with another."""
    own = OBJECTIVES[recipe.objective.objective].default_sampler
    return [
        out / (f"eval_nfe{nfe}.json" if sampler == own else f"eval_{sampler}_nfe{nfe}.json")
        for sampler, nfe in recipe.eval_rows()
    ]


def run_or_collect(recipe: Recipe, out: Path, data_dir: Path, resume: bool = False) -> list[dict]:
    """:func:`run`, unless ``out`` already holds an evaluation for every NFE: then those results."""
    from dm1.eval import read_result

    paths = eval_paths(recipe, out)
    if all(path.exists() for path in paths):
        return [read_result(path) for path in paths]
    return run(recipe, out, data_dir, resume=resume)


def print_table(recipe: Recipe, results: Sequence[dict]) -> None:
    print(f"\n{recipe.name} on {recipe.task} ({recipe.evaluation.eval_episodes} episodes per row)")
    print(
        f"{'sampler':>9} {'NFE':>5} {'success':>8} {'95% CI':>15} {'return':>8} {'length':>8} {'latency ms':>11}"
    )
    for r in results:
        lo, hi = r["success_ci95"]
        print(
            f"{r.get('sampler') or '-':>9} {r['nfe']:>5} {r['success_rate']:>8.3f} {f'[{lo:.3f}, {hi:.3f}]':>15} {r['mean_return']:>8.2f}"
            f" {r['mean_length']:>8.1f} {r['latency_ms']:>11.2f}"
        )
