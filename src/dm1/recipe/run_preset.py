"""``python -m dm1.recipe.run_preset PRESET [recipe options]``: run a preset of :mod:`dm1.recipe.presets` without the recipe
files, e.g. ``python -m dm1.recipe.run_preset mf_disp --task can --quick`` (the same as ``python recipes/mf_disp_can.py
--quick``). ``python -m dm1.recipe.run_preset --list`` prints the presets."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from dm1.cli.errors import USER_ERROR
from dm1.recipe import main as run_recipe
from dm1.recipe.presets import PRESETS, preset

__all__ = ["main"]


def main(argv: Sequence[str] | None = None) -> list[dict] | None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "--list"):
        print(__doc__.strip() if argv[:1] != ["--list"] else "")
        print(
            "presets: "
            + ", ".join(f"{name} ({r.objective.method} on {r.task})" for name, r in PRESETS.items())
        )
        return None
    try:
        recipe = preset(argv[0])
    except ValueError as err:  # an unknown preset is a bad argument, as argparse reports one
        print(f"dm1.recipe.run_preset: error: {err}", file=sys.stderr)
        raise SystemExit(USER_ERROR) from None
    return run_recipe(recipe, argv[1:])


if __name__ == "__main__":
    main()
