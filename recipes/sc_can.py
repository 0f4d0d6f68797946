"""ShortCut flow on low-dim Can (evaluated at 1, 2, 5 and 32 steps)."""

from dm1.recipe import QUICK_LOW_DIM, Recipe, main

RECIPE = Recipe(name="sc", task="can", method="sc", nfe=(1, 2, 5, 32), quick=QUICK_LOW_DIM)

if __name__ == "__main__":
    main(RECIPE)
