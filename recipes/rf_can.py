"""ReFlow (K-step Euler) on low-dim Can (evaluated at 1, 2, 5 and 128 steps)."""

from dm1.recipe import QUICK_LOW_DIM, Recipe, main

RECIPE = Recipe(name="rf", task="can", method="rf", nfe=(1, 2, 5, 128), quick=QUICK_LOW_DIM)

if __name__ == "__main__":
    main(RECIPE)
