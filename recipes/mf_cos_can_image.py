"""MF + InfoNCE-cosine dispersion (tau 0.5, alpha 0.5) on image Can: the paper's weight, scale-invariant.

The third arm of the image dispersion question (``python studies/dispersion_seeds.py --task can
--obs image``): on image Can it spreads the condition embedding most and scores lowest
(docs/results.md, "Can (images): MF vs MF + Disp, 3 seeds")."""

from dm1.recipe import main
from dm1.recipe.presets import preset

RECIPE = preset("mf_cos_image", task="can")

if __name__ == "__main__":
    main(RECIPE)
