"""MF + InfoNCE-cosine dispersion (tau 0.5, alpha 0.5) on low-dim Square: the scale-invariant variant.

InfoNCE-L2 without positive pairs is unbounded below and can be lowered by inflating the embedding;
cosine only sees directions (docs/conventions.md). The image recipe uses it for that reason."""

from dm1.recipe import QUICK_LOW_DIM, Recipe, main

RECIPE = Recipe(
    name="mf_cos", task="square", method="mf", dispersion="infonce_cos", alpha=0.5, quick=QUICK_LOW_DIM
)

if __name__ == "__main__":
    main(RECIPE)
