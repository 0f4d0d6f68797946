"""ReFlow (K-step Euler) on low-dim TwoArmTransport (both arms) (evaluated at 1, 2, 5 and 128 steps)."""

from dm1.recipe import main
from dm1.recipe.presets import preset

RECIPE = preset("rf", task="transport")

if __name__ == "__main__":
    main(RECIPE)
