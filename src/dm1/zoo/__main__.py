"""``python -m dm1.zoo add NAME --checkpoint C --command "..." --commit SHA --results eval_nfe1.json ...``
and ``python -m dm1.zoo check`` (exit 1 listing the problems; a bad file or flag: one line, exit 2): see
:mod:`dm1.zoo`."""

from __future__ import annotations

import argparse
import platform
import sys
from collections.abc import Sequence

from dm1.cli.errors import one_line_errors
from dm1.utils.atomic import check_writable
from dm1.zoo import add_policy, verify


def _machine() -> str:
    from dm1.cli.types import available_cores

    return f"{platform.machine()} CPU, {available_cores()} cores"


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="dm1-zoo",
        description="Add a trained policy to the zoo (add) or check every entry against its file (check).",
    )
    p.add_argument("--zoo", default="zoo", help="the zoo folder (default zoo/)")
    sub = p.add_subparsers(dest="verb", required=True)
    add = sub.add_parser("add", help="publish a training checkpoint as an inference-only zoo entry")
    add.add_argument("name", help="file stem of the entry, e.g. square_mf_disp")
    add.add_argument("--checkpoint", required=True, help="the training checkpoint")
    add.add_argument("--command", required=True, help="the command that trained it")
    add.add_argument("--commit", required=True, help="the dm1 commit it was trained at")
    add.add_argument("--results", nargs="+", required=True, help="its evaluation JSON files")
    add.add_argument("--machine", default=None, help="what it was trained on (default: this machine)")
    add.add_argument("--training-minutes", type=float, default=None, help="default: from train_log.csv")
    add.add_argument(
        "--act-steps",
        type=int,
        default=None,
        help="actions per chunk the entry executes by default (default: the checkpoint's spec)",
    )
    sub.add_parser("check", help="verify every manifest row against its file")
    args = p.parse_args(argv)
    with one_line_errors("dm1-zoo"):
        if args.verb == "add":
            check_writable(args.zoo, "zoo entry")
            row = add_policy(
                args.zoo,
                args.name,
                args.checkpoint,
                command=args.command,
                commit=args.commit,
                results=args.results,
                machine=args.machine or _machine(),
                training_minutes=args.training_minutes,
                act_steps=args.act_steps,
            )
            print(f"{args.zoo}/{row['file']}: {row['bytes']} bytes, sha256 {row['sha256']}")
            return 0
        problems = verify(args.zoo)
    for problem in problems:
        print(problem, file=sys.stderr)
    print(f"{args.zoo}: {'ok' if not problems else f'{len(problems)} problem(s)'}")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
