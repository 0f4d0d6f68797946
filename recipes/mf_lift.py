"""MeanFlow without dispersion on low-dim Lift."""

from dm1.presets import preset
from dm1.recipe import main

RECIPE = preset("mf", task="lift")

if __name__ == "__main__":
    main(RECIPE)
