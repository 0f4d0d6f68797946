"""ShortCut + hinge dispersion (margin 2.0, alpha 0.5) on low-dim Square."""

from dm1.recipe import QUICK_LOW_DIM, Recipe, main

RECIPE = Recipe(
    name="sc_hinge",
    task="square",
    method="sc",
    dispersion="hinge",
    alpha=0.5,
    dispersion_kwargs={"margin": 2.0},
    nfe=(1, 2, 5, 32),
    quick=QUICK_LOW_DIM,
)

if __name__ == "__main__":
    main(RECIPE)
