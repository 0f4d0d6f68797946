"""MeanFlow without dispersion on low-dim Square."""

from dm1.recipe import QUICK_LOW_DIM, Recipe, main

RECIPE = Recipe(name="mf", task="square", method="mf", quick=QUICK_LOW_DIM)

if __name__ == "__main__":
    main(RECIPE)
