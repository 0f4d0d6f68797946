"""ShortCut + covariance dispersion (alpha 0.1) on low-dim Square."""

from dm1.recipe import QUICK_LOW_DIM, Recipe, main

RECIPE = Recipe(
    name="sc_cov",
    task="square",
    method="sc",
    dispersion="covariance",
    alpha=0.1,
    nfe=(1, 2, 5, 32),
    quick=QUICK_LOW_DIM,
)

if __name__ == "__main__":
    main(RECIPE)
