"""Command line of ``dm1-eval`` / ``python -m dm1.eval`` (run ``dm1-eval --help``).

The result goes to ``--out``, or else to :data:`DEFAULT_OUT_DIR` under a name made of the policy, NFE,
sampler, seed and episode count (:func:`default_out`); the summary line printed names the file.

Under ``torchrun --nproc-per-node N -m dm1.eval ...`` the ``--num-envs`` envs are shared among the N
processes (gloo), with the episodes and success rate of a one-process run; rank 0 writes ``--out`` and
the MCAP logs and prints the summary.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from dataclasses import fields
from pathlib import Path

from dm1.cli.errors import one_line_errors
from dm1.cli.types import add_memory_budget_flag, at_least, task_name
from dm1.eval.evaluate import evaluate
from dm1.eval.policy_loading import load_factory
from dm1.eval.remote import load_command
from dm1.eval.setup import EvalSetup
from dm1.samplers import replace_sampler, sampler_name
from dm1.tasks import TASKS
from dm1.train.inference_checkpoint import load_policy
from dm1.utils.atomic import check_writable
from dm1.utils.checks import check_range
from dm1.utils.dataclass_flags import add_field_flags, apply_naming_the_flag, flag_of, given_fields
from dm1.utils.distributed import DistributedContext
from dm1.utils.output_lock import lock_output

__all__ = ["DEFAULT_OUT_DIR", "default_out", "main", "parser"]

DEFAULT_OUT_DIR = Path("runs") / "eval"
"""Where a result goes without ``--out`` (relative to the working directory)."""


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dm1-eval", description="Evaluate a dm1 policy on a task.")
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--checkpoint", help="checkpoint path (read by dm1.eval.load_policy)")
    source.add_argument("--policy", help="'package.module:factory' returning a dm1.eval.LoadedPolicy")
    source.add_argument(
        "--policy-command",
        metavar="CMD",
        help="a policy served by this command over stdin/stdout (dm1.eval.remote; docs/envs.md), any framework",
    )
    p.add_argument(
        "--task",
        default=None,
        type=task_name,
        help=f"task, one of {sorted(TASKS)} (default: the one the policy was trained on)",
    )
    add_field_flags(p, EvalSetup("lift"))  # the fields of the run; the contract comes from the policy
    p.add_argument(
        "--out",
        default=None,
        help=f"results JSON path (default: {DEFAULT_OUT_DIR}/<policy>_nfe<K>[_<sampler>]_seed<S>_<E>ep.json)",
    )
    p.add_argument(
        "--mcap",
        type=at_least(0),
        default=0,
        metavar="N",
        help="write the first N episodes as MCAP logs (Foxglove) to --mcap-dir",
    )
    p.add_argument("--mcap-dir", default=None, help="MCAP folder (default: <--out without .json>_mcap/)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument(
        "--policy-timeout",
        type=float,
        default=60.0,
        metavar="S",
        help="with --policy-command: the longest wait for one answer of the policy process (default 60 s)",
    )
    add_memory_budget_flag(p)
    return p


def default_out(source: str, kind: str, setup: EvalSetup, nfe: int | None) -> Path:
    """The result path without ``--out``: ``DEFAULT_OUT_DIR/<policy>_nfe<K>[_<sampler>]_seed<S>_<E>ep.json``.

    ``<policy>`` is a checkpoint's file stem (its folder's name for a run's ``checkpoint.pt``), a factory's
    ``module_factory``, or ``policy_command``; ``kind`` is which of ``checkpoint``, ``policy``, ``command``
    ``source`` is."""
    if kind == "checkpoint":
        path = Path(source)
        label = path.parent.name if path.stem == "checkpoint" and path.parent.name else path.stem
    elif kind == "policy":
        label = source.replace(":", "_").replace(".", "_")
    else:
        label = "policy_command"
    sampler = f"_{setup.sampler}" if setup.sampler else ""
    return DEFAULT_OUT_DIR / f"{label}_nfe{nfe}{sampler}_seed{setup.seed}_{setup.episodes}ep.json"


def _episode_recorder_from_args(args: argparse.Namespace, out: Path, loaded, setup: EvalSetup):
    """An :class:`~dm1.rollout_log.EpisodeRecorder` of the first ``--mcap`` episodes."""
    from dm1.rollout_log import EpisodeRecorder

    return EpisodeRecorder.for_setup(
        Path(args.mcap_dir) if args.mcap_dir else out.with_name(f"{out.stem}_mcap"),
        setup,
        args.mcap,
        nfe=getattr(loaded.policy, "nfe", None),
    )


def main(argv: Sequence[str] | None = None) -> dict:
    """Run the evaluation described by ``argv``, write its result (``--out`` or :func:`default_out`) and
    print a one-line summary naming the file. A bad checkpoint or a failed evaluation is one line on
    stderr (:mod:`dm1.cli.errors`)."""
    args = parser().parse_args(argv)
    with one_line_errors("dm1-eval"):
        return _evaluate(args)


def _check_sampler(policy, name: str | None, nfe: int | None, source: str) -> None:
    """A usage error naming the flag when ``--sampler``/``--nfe`` do not fit the policy's network (a
    sampler of the other family, more steps than a diffusion chain has), before any episode runs."""
    sampler = getattr(policy, "sampler", None)
    if sampler is None or (name is None and nfe is None):
        return
    own = sampler_name(sampler)
    if own is None:
        return
    try:
        replace_sampler(sampler, name or own, nfe)
    except ValueError as err:
        flags = " ".join(f for f, v in (("--sampler", name), ("--nfe", nfe)) if v is not None)
        parser().error(f"{flags}: {err} ({source})")


def _evaluate(args: argparse.Namespace) -> dict:
    if args.out is not None:
        if Path(args.out).is_dir():
            parser().error(f"--out: {args.out} is a folder; give the result's .json file")
        check_writable(Path(args.out).parent, "--out result")  # before the evaluation, not after it
    given = given_fields(args, EvalSetup("lift"))
    flags = {f.name: flag_of(f) for f in fields(EvalSetup)}
    try:  # the values alone, before any checkpoint is read
        apply_naming_the_flag(lambda **changes: EvalSetup("lift", **changes), given, flags)
    except ValueError as err:
        parser().error(str(err))
    try:
        check_range(
            "--policy-timeout", args.policy_timeout, low=0, low_inclusive=False, finite=True, suffix="seconds"
        )
    except ValueError as err:
        parser().error(str(err))
    if args.checkpoint:
        loaded = load_policy(args.checkpoint)
    elif args.policy:
        loaded = load_factory(args.policy)
    else:
        loaded = load_command(args.policy_command, args.policy_timeout)
    source = args.checkpoint or args.policy or args.policy_command
    try:
        return _evaluate_loaded(args, given, loaded, source)
    finally:
        if hasattr(loaded.policy, "close"):
            loaded.policy.close()


def _evaluate_loaded(args: argparse.Namespace, given: dict, loaded, source: str) -> dict:
    try:
        task = loaded.resolve_task(args.task)
    except ValueError as err:
        parser().error(f"{source}: {err} (--task)")
    act_steps = given.get("act_steps")
    if act_steps is not None and act_steps > loaded.spec.chunk_len:
        parser().error(
            f"--act-steps {act_steps}: the policy plans chunks of {loaded.spec.chunk_len} actions ({source})"
        )
    _check_sampler(loaded.policy, given.get("sampler"), given.get("nfe"), source)
    setup = EvalSetup.for_policy(loaded, task, **given)  # the contract's errors: one line (obs keys)
    nfe = setup.nfe if setup.nfe is not None else getattr(loaded.policy, "nfe", None)
    kind = "checkpoint" if args.checkpoint else "policy" if args.policy else "command"
    if args.out is not None:
        out = Path(args.out)  # its folder was probed before the policy was loaded
    else:
        out = default_out(source, kind, setup, nfe)
        check_writable(out.parent, "result")
    distributed = DistributedContext.from_env(backend="gloo")
    try:
        with lock_output(out, "evaluation", enabled=distributed.is_main):
            recorder = (
                _episode_recorder_from_args(args, out, loaded, setup)
                if args.mcap and distributed.is_main
                else None
            )
            result = evaluate(
                loaded.policy,
                setup,
                out=out,
                progress=not args.quiet,
                episode_callback=recorder,
                distributed=distributed,
            )
    finally:
        distributed.close()
    data = result.to_dict()
    if distributed.is_main:
        summary = {k: data[k] for k in ("task", "method", "nfe", "episodes", "success_rate", "success_ci95")}
        print(json.dumps(summary | {"out": str(out)}))
    return data
