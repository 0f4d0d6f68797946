"""MF + dispersion (InfoNCE-L2, alpha 0.5) on low-dim Lift; ``make demo`` runs it with ``--quick``."""

from dm1.recipe import QUICK_LOW_DIM, Recipe, main

RECIPE = Recipe(
    name="mf_disp", task="lift", method="mf", dispersion="infonce_l2", alpha=0.5, quick=QUICK_LOW_DIM
)

if __name__ == "__main__":
    main(RECIPE)
