"""ShortCut flow on low-dim TwoArmTransport (both arms) (evaluated at 1, 2, 5 and 32 steps)."""

from dm1.recipe import main
from dm1.recipe.presets import preset

RECIPE = preset("sc", task="transport")

if __name__ == "__main__":
    main(RECIPE)
