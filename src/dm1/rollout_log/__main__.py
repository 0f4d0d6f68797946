"""``python -m dm1.rollout_log recover FILE.partial.mcap [--out F] [--overwrite]``: a killed logger's
partial file as a complete MCAP file that Foxglove and any MCAP reader open
(:func:`~dm1.rollout_log.mcap_recover.recover_mcap`)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from dm1.cli.errors import one_line_errors
from dm1.rollout_log.mcap_recover import recover_mcap


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m dm1.rollout_log", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    recover = sub.add_parser("recover", help="rewrite a killed logger's <stem>.partial.mcap as <stem>.mcap")
    recover.add_argument("partial", help="the .partial.mcap file")
    recover.add_argument("--out", default=None, help="where to write (default: <stem>.mcap beside it)")
    recover.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    args = parser.parse_args(argv)
    with one_line_errors("dm1.rollout_log"):
        try:
            log = recover_mcap(args.partial, args.out, overwrite=args.overwrite)
        except ValueError as err:
            raise OSError(str(err)) from None  # a file that is not MCAP: a user error, one line
    print(f"wrote {log.path}: {log.messages} messages, {log.steps} control steps")
    return 0


if __name__ == "__main__":
    sys.exit(main())
