"""MeanFlow without dispersion on low-dim TwoArmTransport (both arms)."""

from dm1.presets import preset
from dm1.recipe import main

RECIPE = preset("mf", task="transport")

if __name__ == "__main__":
    main(RECIPE)
