"""MF + dispersion (InfoNCE-L2, alpha 0.02) on low-dim TwoArmTransport (both arms, 700-step episodes).

The observation holds both arms' end-effector poses and grippers plus the task's object state (59 values);
actions are 14-dimensional (``[robot0 arm(6), grip, robot1 arm(6), grip]``). Demonstrations come from
the scripted two-arm expert (``docs/experts.md``). The baselines: ``recipes/{rf,sc,mf}_transport.py``, or all four with
``python -m dm1.recipe.sweep --tasks transport --recipes rf sc mf mf_disp``."""

from dm1.recipe import main
from dm1.recipe.presets import preset

RECIPE = preset("mf_disp", task="transport")

if __name__ == "__main__":
    main(RECIPE)
