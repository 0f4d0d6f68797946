"""MF + InfoNCE-cosine dispersion (tau 0.5, alpha 0.5) on low-dim Square: the scale-invariant variant.

InfoNCE-L2 without positive pairs is unbounded below and can be lowered by inflating the embedding;
cosine only sees directions (docs/conventions.md). dm1 normalises L2 by the batch spread instead."""

from dm1.recipe import main
from dm1.recipe.presets import preset

RECIPE = preset("mf_cos", task="square")

if __name__ == "__main__":
    main(RECIPE)
