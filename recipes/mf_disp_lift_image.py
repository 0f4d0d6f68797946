"""MF + dispersion on Lift from one 84x84 eye-in-hand camera (ViT encoder) plus proprioception.

The MeanFlow target uses the fused JVP (one pass through the ViT with its random shift); split mode's
hand-written JVP is exact here too and costs about the same (the ViT dominates the step).
Dispersion is InfoNCE-cosine here, not the paper's InfoNCE-L2: L2 without positive pairs is unbounded
below, and on the ViT condition the encoder minimises it by inflating its output (norm 211 vs 13 without
dispersion after 400 steps) while the flow loss stalls; cosine is scale-invariant (docs/results.md, image
pipeline)."""

from dm1.recipe import main
from dm1.recipe.presets import preset

RECIPE = preset("mf_disp_image", task="lift")

if __name__ == "__main__":
    main(RECIPE)
