"""Command line: ``python -m dm1.experts --task square --episodes 200 --out data/square.hdf5``.

Options: ``--obs {low_dim,image}``, ``--cameras CAM [CAM ...]`` (default: the task's first camera),
``--image-size PX``, ``--seed BASE`` (see :mod:`dm1.experts.seeds`), ``--workers N``,
``--max-attempts N``, ``--valid-fraction F``, ``--unimodal`` (all knobs off), ``--action-noise STD``
(DART-style noise on the executed arm actions; :class:`~dm1.experts.ExpertConfig`), ``--overwrite``
(replace an existing ``--out``; without it, one is refused).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from dm1.cli.errors import one_line_errors
from dm1.cli.types import at_least
from dm1.experts.collect import CollectSpec, collect
from dm1.experts.config import ExpertConfig
from dm1.tasks import TASKS, get_task
from dm1.utils.atomic import check_writable
from dm1.utils.output_lock import lock_output


def build_parser() -> argparse.ArgumentParser:
    """The CLI's argument parser."""
    parser = argparse.ArgumentParser(
        prog="dm1-collect",
        description="Write scripted expert demonstrations of a robosuite task (robomimic HDF5 or LeRobotDataset).",
    )
    parser.add_argument("--task", required=True, help=f"one of {sorted(TASKS)}")
    parser.add_argument("--episodes", type=at_least(1), required=True, help="successful demos to write")
    parser.add_argument("--out", required=True, help="destination .hdf5 file (with --format lerobot: folder)")
    parser.add_argument(
        "--format",
        choices=("hdf5", "lerobot"),
        default="hdf5",
        help="robomimic HDF5, or a LeRobotDataset v3.0 folder (dm1.data.lerobot_export)",
    )
    parser.add_argument("--obs", choices=("low_dim", "image"), default="low_dim")
    parser.add_argument("--cameras", nargs="+", default=None, help="cameras for --obs image")
    parser.add_argument("--image-size", type=at_least(1), default=84)
    parser.add_argument("--seed", type=int, default=0, help="base seed in [0, 100)")
    parser.add_argument("--workers", type=at_least(1), default=1)
    parser.add_argument("--max-attempts", type=at_least(1), default=None)
    parser.add_argument("--valid-fraction", type=float, default=0.1)
    parser.add_argument("--unimodal", action="store_true", help="turn every diversity knob off")
    parser.add_argument(
        "--action-noise",
        type=float,
        default=0.0,
        help="std of noise on the executed arm actions; the demos record the expert's clean actions",
    )
    parser.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Parse ``argv``, collect, print a one-line summary; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        task = get_task(args.task)
        cameras = tuple(args.cameras or (task.cameras[0],)) if args.obs == "image" else ()
        spec = CollectSpec(
            args.task,
            args.obs,
            cameras,
            args.image_size,
            ExpertConfig(multimodal=not args.unimodal, action_noise=args.action_noise),
        )
        spec.env_args()
    except (KeyError, ValueError) as error:
        parser.error(str(error.args[0]) if error.args else str(error))
    if Path(args.out).is_dir() and args.format == "hdf5":
        parser.error(f"--out: {args.out} is a folder; give the .hdf5 file to write")
    if Path(args.out).exists() and not args.overwrite:
        parser.error(f"--out: {args.out} exists; give --overwrite to replace it")
    with one_line_errors("dm1-collect"):
        check_writable(Path(args.out).parent, "--out demonstrations")  # before the collection, not after it
        with (
            lock_output(args.out, "dataset"),
            tempfile.TemporaryDirectory(dir=Path(args.out).parent, prefix=".collect.") as scratch,
        ):
            hdf5 = Path(scratch) / "demos.hdf5" if args.format == "lerobot" else Path(args.out)
            result = collect(
                spec,
                args.episodes,
                hdf5,
                seed=args.seed,
                workers=args.workers,
                max_attempts=args.max_attempts,
                valid_fraction=args.valid_fraction,
            )
            if args.format == "lerobot":
                from dm1.data.lerobot_export import export_lerobot

                export_lerobot(hdf5, args.out, overwrite=args.overwrite)
    mean = sum(result.lengths) / len(result.lengths)
    print(
        f"{args.task}: {result.written}/{result.attempts} successful "
        f"({100 * result.success_rate:.1f}%), mean length {mean:.1f} steps -> {args.out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
