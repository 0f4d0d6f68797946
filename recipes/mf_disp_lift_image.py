"""MF + dispersion on Lift from one 84x84 eye-in-hand camera (ViT encoder) plus proprioception.

The ViT's random-shift augmentation makes the network stochastic in training mode, so the MeanFlow
target uses the fused JVP (one pass)."""

from dm1.recipe import QUICK_IMAGE, Recipe, main

RECIPE = Recipe(
    name="mf_disp_image",
    task="lift",
    method="mf",
    dispersion="infonce_l2",
    alpha=0.5,
    obs="image",
    cameras=("robot0_eye_in_hand",),
    image_size=84,
    jvp="fused",
    quick=QUICK_IMAGE,
)

if __name__ == "__main__":
    main(RECIPE)
