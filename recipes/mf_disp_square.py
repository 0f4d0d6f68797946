"""MF + dispersion (InfoNCE-L2, alpha 0.02) on low-dim Square.

Why alpha 0.02 and not the paper's 0.5: ``recipes/mf_disp_can.py`` and ``docs/results.md``."""

from dm1.recipe import QUICK_LOW_DIM, Recipe, main

RECIPE = Recipe(
    name="mf_disp", task="square", method="mf", dispersion="infonce_l2", alpha=0.02, quick=QUICK_LOW_DIM
)

if __name__ == "__main__":
    main(RECIPE)
