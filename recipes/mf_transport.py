"""MeanFlow without dispersion on low-dim TwoArmTransport (both arms)."""

from dm1.recipe import main
from dm1.recipe.presets import preset

RECIPE = preset("mf", task="transport")

if __name__ == "__main__":
    main(RECIPE)
