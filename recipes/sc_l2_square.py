"""ShortCut + InfoNCE-L2 dispersion (tau 0.5, alpha 0.5) on low-dim Square."""

from dm1.recipe import QUICK_LOW_DIM, Recipe, main

RECIPE = Recipe(
    name="sc_l2",
    task="square",
    method="sc",
    dispersion="infonce_l2",
    alpha=0.5,
    nfe=(1, 2, 5, 32),
    quick=QUICK_LOW_DIM,
)

if __name__ == "__main__":
    main(RECIPE)
