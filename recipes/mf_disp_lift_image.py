"""MF + dispersion on Lift from one 84x84 eye-in-hand camera (ViT encoder) plus proprioception.

The MeanFlow target uses the fused JVP (one pass through the ViT with its random shift); split mode's
hand-written JVP is exact here too and costs about the same (the ViT dominates the step).
Dispersion is InfoNCE-L2 with distances in units of the batch spread (``mf_disp_image``): the paper's
unnormalised L2 has no positive pairs and is unbounded below, and on the ViT condition the encoder
minimised it by inflating its output (norm 211 vs 13 without dispersion after 400 steps); the
normalised one cannot be lowered that way (studies/history.md, "Image pipeline")."""

from dm1.recipe import main
from dm1.recipe.presets import preset

RECIPE = preset("mf_disp_image", task="lift")

if __name__ == "__main__":
    main(RECIPE)
