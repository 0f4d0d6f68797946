"""ShortCut + covariance dispersion (alpha 0.1) on low-dim Square."""

from dm1.presets import preset
from dm1.recipe import main

RECIPE = preset("sc_cov", task="square")

if __name__ == "__main__":
    main(RECIPE)
