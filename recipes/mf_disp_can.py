"""MF + dispersion (InfoNCE-L2, alpha 0.02) on low-dim Can.

Dispersion on ``time_embed``, ``interval_embed`` and ``cond_embed`` (DM1's layers). alpha is 0.02, not the
paper's 0.5: with MeanFlow's plain MSE (no adaptive weight) the regularizer at 0.5 pulls the one-step
map off its target (Can, 10 000 steps, 1 NFE: 0.98 without dispersion, 0.46 at alpha 0.5, 0.76 at 0.1,
0.98 at 0.02; studies/history.md, "Dispersion on the new learner"); at 0.02 it still raises the
condition embedding's effective rank from 16 to 26. The demonstrations are the scripted expert's with
DART-style noise on the executed actions (std 0.1; the demos record the clean actions), as on Square:
1.00 (50/50) at 1 NFE on held-out evaluation seed 7 against 0.88 on clean demos (docs/results.md)."""

from dm1.recipe import main
from dm1.recipe.presets import preset

RECIPE = preset("mf_disp", task="can")

if __name__ == "__main__":
    main(RECIPE)
