"""MF + dispersion (InfoNCE-L2, alpha 0.02) on low-dim Square.

Why alpha 0.02 and not the paper's 0.5: ``recipes/mf_disp_can.py`` and ``docs/results.md``."""

from dm1.recipe import main
from dm1.recipe.presets import preset

RECIPE = preset("mf_disp", task="square")

if __name__ == "__main__":
    main(RECIPE)
