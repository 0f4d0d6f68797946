"""MeanFlow without dispersion on image Square (the control of ``mf_disp_square_image.py``: the same
cameras, network, data and budget)."""

from dm1.recipe import main
from dm1.recipe.presets import preset

RECIPE = preset("mf_image", task="square")

if __name__ == "__main__":
    main(RECIPE)
