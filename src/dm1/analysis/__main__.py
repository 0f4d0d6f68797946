"""``dm1-analysis <program> [options]`` (or ``python -m dm1.analysis <program>``): one of the study
programs of :mod:`dm1.analysis`, with its own options (``dm1-analysis <program> --help``)."""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence

PROGRAMS = (
    "collapse",
    "dispersion_seeds",
    "efficiency_study",
    "fit_report",
    "learner_ablation",
    "plain_reference",
    "success_curve",
    "task_progress",
)


def main(argv: Sequence[str] | None = None) -> None:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print(f"usage: dm1-analysis PROGRAM [options]\nprograms: {', '.join(PROGRAMS)}")
        raise SystemExit(0 if args else 2)
    name = args[0].replace("-", "_")
    if name not in PROGRAMS:
        print(f"dm1-analysis: unknown program {args[0]!r}; one of {', '.join(PROGRAMS)}", file=sys.stderr)
        raise SystemExit(2)
    importlib.import_module(f"dm1.analysis.{name}").main(args[1:])


if __name__ == "__main__":
    main()
