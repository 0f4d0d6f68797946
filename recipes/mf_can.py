"""MeanFlow without dispersion on low-dim Can."""

from dm1.recipe import main
from dm1.recipe.presets import preset

RECIPE = preset("mf", task="can")

if __name__ == "__main__":
    main(RECIPE)
