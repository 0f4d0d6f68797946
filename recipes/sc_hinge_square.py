"""ShortCut + hinge dispersion (margin 2.0, alpha 0.5) on low-dim Square."""

from dm1.presets import preset
from dm1.recipe import main

RECIPE = preset("sc_hinge", task="square")

if __name__ == "__main__":
    main(RECIPE)
