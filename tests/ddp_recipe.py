"""Test script for ``torchrun``: a tiny MF + Disp recipe on Lift trained by every process, evaluated by rank 0.

``torchrun --nproc-per-node 2 tests/ddp_recipe.py OUT DATA_DIR``.
"""

from __future__ import annotations

import sys

from dm1.recipe import Recipe, main

TINY = Recipe(name="mf_disp", task="lift").with_(
    method="mf",
    dispersion="infonce_l2",
    demos=3,
    train_steps=20,
    batch_size=32,
    width=32,
    depth=1,
    nfe=(1,),
    eval_episodes=1,
    max_episode_steps=12,
    num_envs=1,
    mcap_episodes=0,
)

if __name__ == "__main__":
    main(TINY, ["--out", sys.argv[1], "--data-dir", sys.argv[2], "--device", "cpu"])
