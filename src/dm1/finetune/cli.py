"""The command line of a fine-tuning recipe (``recipes/ft_*.py``): every :class:`FinetuneConfig` field
is a flag; the run goes to ``--out`` (default ``runs/<name>``); ``--resume`` continues it exactly; at
the end the fine-tuned policy is evaluated at its NFE on ``eval_episodes`` episodes of ``eval_seed``
(``<out>/eval_nfe<K>.json``), its first ``mcap_episodes`` episodes logged as MCAP (``<out>/mcap/``)."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import fields, replace
from pathlib import Path

import torch

from dm1.cli.errors import one_line_errors
from dm1.cli.types import add_memory_budget_flag, at_least, default_threads
from dm1.finetune.config import FinetuneConfig
from dm1.finetune.ppo import CHECKPOINT_NAME, POLICY_NAME, Finetuner
from dm1.utils.atomic import check_writable
from dm1.utils.dataclass_flags import add_field_flags, apply_naming_the_flag, flag_of, given_fields
from dm1.utils.output_lock import lock_output

__all__ = ["main"]


def _parser(config: FinetuneConfig) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        description=f"dm1 fine-tuning recipe {config.name}: PPO on the pretrained policy {config.init}, "
        "one action chunk per decision. Every field is a flag; its default is the recipe's."
    )
    p.add_argument("--out", default=None, help=f"run folder (default runs/{config.name})")
    p.add_argument("--resume", action="store_true", help=f"continue from <out>/{CHECKPOINT_NAME}")
    p.add_argument("--overwrite", action="store_true", help="replace the run in --out")
    p.add_argument(
        "--threads",
        type=at_least(1),
        default=None,
        help=f"torch threads of the learner (default: OMP_NUM_THREADS if set, else every core: here {default_threads()})",
    )
    add_memory_budget_flag(p)
    add_field_flags(p.add_argument_group("fine-tuning"), config)
    return p


def main(config: FinetuneConfig, argv: Sequence[str] | None = None) -> list[dict]:
    """Parse ``argv`` over ``config``, fine-tune, evaluate; returns the iterations' log rows."""
    parser = _parser(config)
    args = parser.parse_args(argv)
    if args.resume and args.overwrite:
        parser.error("--resume continues the run in --out, --overwrite replaces it: give one")
    given = given_fields(args, config)
    try:
        config = apply_naming_the_flag(
            lambda **c: replace(config, **c), given, {f.name: flag_of(f) for f in fields(config)}
        )
    except ValueError as err:
        parser.error(str(err))
    if not config.init:
        parser.error("--init: give the pretrained policy (a checkpoint or zoo/<name>.pt)")
    out = Path(args.out) if args.out else Path("runs") / config.name
    if (out / CHECKPOINT_NAME).exists() and not (args.resume or args.overwrite):
        parser.error(f"--out: {out} holds a fine-tuning run; --resume continues it, --overwrite replaces it")
    if args.resume and not (out / CHECKPOINT_NAME).exists():
        parser.error(f"--resume: no {out / CHECKPOINT_NAME}")
    torch.set_num_threads(args.threads or default_threads())
    with one_line_errors(config.name), lock_output(out, "fine-tuning run"):
        check_writable(out, "fine-tuning run")
        rows = Finetuner(config, out, resume=args.resume).run()
        if config.eval_episodes:
            _evaluate(config, out)
    return rows


def _evaluate(config: FinetuneConfig, out: Path) -> None:
    from dm1.eval import EvalSetup, evaluate, load_policy
    from dm1.rollout_log import EpisodeRecorder

    loaded = load_policy(out / POLICY_NAME)
    setup = EvalSetup.for_policy(
        loaded,
        episodes=config.eval_episodes,
        seed=config.eval_seed,
        num_envs=config.num_envs,
        method=config.name,
    )
    nfe = getattr(loaded.policy, "nfe", loaded.spec.nfe)
    recorder = (
        EpisodeRecorder.for_setup(out / "mcap", setup, config.mcap_episodes, nfe=nfe)
        if config.mcap_episodes
        else None
    )
    result = evaluate(
        loaded.policy, setup, out=out / f"eval_nfe{nfe}.json", progress=True, episode_callback=recorder
    )
    print(
        f"{config.name}: success {result.success_rate:.2f} over {result.episodes} episodes at {nfe} NFE "
        f"-> {out / f'eval_nfe{nfe}.json'}"
    )
