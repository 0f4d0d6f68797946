"""ShortCut + covariance dispersion (alpha 0.1) on low-dim Square."""

from dm1.recipe import main
from dm1.recipe.presets import preset

RECIPE = preset("sc_cov", task="square")

if __name__ == "__main__":
    main(RECIPE)
