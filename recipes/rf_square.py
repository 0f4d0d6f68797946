"""ReFlow (K-step Euler) on low-dim Square (evaluated at 1, 2, 5 and 128 steps)."""

from dm1.recipe import main
from dm1.recipe.presets import preset

RECIPE = preset("rf", task="square")

if __name__ == "__main__":
    main(RECIPE)
