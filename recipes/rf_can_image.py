"""Rectified flow on image Can, evaluated at 1, 2, 5 and 128 Euler steps (the multi-step baseline of
``mf_disp_can_image.py``: the same cameras, network, data and budget)."""

from dm1.recipe import main
from dm1.recipe.presets import preset

RECIPE = preset("rf_image", task="can")

if __name__ == "__main__":
    main(RECIPE)
