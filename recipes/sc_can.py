"""ShortCut flow on low-dim Can (evaluated at 1, 2, 5 and 32 steps)."""

from dm1.recipe import main
from dm1.recipe.presets import preset

RECIPE = preset("sc", task="can")

if __name__ == "__main__":
    main(RECIPE)
