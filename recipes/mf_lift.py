"""MeanFlow without dispersion on low-dim Lift."""

from dm1.recipe import main
from dm1.recipe.presets import preset

RECIPE = preset("mf", task="lift")

if __name__ == "__main__":
    main(RECIPE)
