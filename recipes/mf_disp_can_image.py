"""MF + dispersion on image Can: agentview and eye-in-hand at 84x84 (a CNN each) plus the arm's
proprioception, one network evaluation per chunk: the paper's headline setting.

The demonstrations are Can's scripted DART-style ones with the two cameras rendered once from their
recorded states (``data/can_image_200_noise0.1_agentview+robot0_eye_in_hand_84px.hdf5``, made on the first
run). Dispersion is InfoNCE-L2 (normalised, 0.02) on DM1's layers, as low-dim ``mf_disp``: over 3 training
seeds it scored 0.99 against 0.72 for InfoNCE-cosine at 0.5 (``mf_cos_can_image.py``). The cost plan and
the results are in docs/results.md, "Can (images)"."""

from dm1.recipe import main
from dm1.recipe.presets import preset

RECIPE = preset("mf_disp_image", task="can")

if __name__ == "__main__":
    main(RECIPE)
