"""MF + dispersion (InfoNCE-L2, alpha 0.02, on DM1's layers) on low-dim Stack, the fifth task: the red
cube onto the green one. Can's and Square's lessons: DART-style demonstrations (std 0.1; the demos
record the clean actions) and 2 of the 4 actions of a chunk executed before re-planning
(``dm1/tasks/stack.py``)."""

from dm1.recipe import main
from dm1.recipe.presets import preset

RECIPE = preset("mf_disp", task="stack")

if __name__ == "__main__":
    main(RECIPE)
