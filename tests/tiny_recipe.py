"""Test helper: the tiny MF + Disp recipe on Lift (3 demos, 20 steps, a 32-wide net) the recipe tests run."""

from __future__ import annotations

from dm1.recipe import Recipe

TINY = Recipe(name="mf_disp", task="lift").with_(
    objective="meanflow",
    dispersion="infonce_l2",
    demos=3,
    train_steps=20,
    batch_size=32,
    width=32,
    depth=1,
    warmup_steps=2,
    nfe=(1, 2),
    eval_episodes=2,
    max_episode_steps=12,
    num_envs=1,
    mcap_episodes=1,
)
