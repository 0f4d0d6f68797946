"""Test script for ``torchrun``: a tiny MF + Disp recipe on Lift, trained and evaluated (sharded) by every
process, written by rank 0.

``torchrun --nproc-per-node 2 tests/ddp_recipe.py OUT DATA_DIR``.
"""

from __future__ import annotations

import sys

from dm1.recipe import main
from tiny_recipe import TINY

RECIPE = TINY.with_(nfe=(1,), eval_episodes=1, mcap_episodes=0)


if __name__ == "__main__":
    main(RECIPE, ["--out", sys.argv[1], "--data-dir", sys.argv[2], "--device", "cpu"])
