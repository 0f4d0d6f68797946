"""``dm1-train PRESET [recipe options]``: a preset of :mod:`dm1.recipe.presets` run as its recipe file
would run it; ``dm1-train --list`` prints the presets with what each one is."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from dm1.cli.errors import USER_ERROR
from dm1.recipe import main as run_recipe
from dm1.recipe.presets import PRESETS, describe, preset

__all__ = ["main"]

USAGE = """usage: dm1-train PRESET [recipe options]

Collect demonstrations, train and evaluate one of dm1's preset recipes, as its recipe file does:
  dm1-train mf_disp --task can --quick     the same as: python recipes/mf_disp_can.py --quick
  dm1-train PRESET --help                  every recipe option of PRESET, with its default
  dm1-train --list                         the presets"""


def preset_table() -> str:
    """The presets, one per line: name, then what it is (:func:`~dm1.recipe.presets.describe`)."""
    width = max(map(len, PRESETS))
    return "\n".join(f"  {name:<{width}}  {describe(recipe)}" for name, recipe in PRESETS.items())


def main(argv: Sequence[str] | None = None) -> list[dict] | None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "--list"):
        if argv[:1] != ["--list"]:
            print(USAGE + "\n")
        print("presets (--task moves one to another task):\n" + preset_table())
        return None
    try:
        recipe = preset(argv[0])
    except ValueError as err:  # an unknown preset is a bad argument, as argparse reports one
        print(f"dm1-train: error: {err}", file=sys.stderr)
        raise SystemExit(USER_ERROR) from None
    return run_recipe(recipe, argv[1:])


if __name__ == "__main__":
    main()
