"""ShortCut + InfoNCE-cosine dispersion (tau 0.5, alpha 0.5) on low-dim Square."""

from dm1.recipe import main
from dm1.recipe.presets import preset

RECIPE = preset("sc_cos", task="square")

if __name__ == "__main__":
    main(RECIPE)
