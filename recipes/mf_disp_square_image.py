"""MF + dispersion on image Square: agentview and eye-in-hand at 84x84 (a CNN each) plus the arm's
proprioception, one network evaluation per chunk, 2 of its 4 actions executed before re-planning.

The demonstrations are Square's scripted DART-style ones with the two cameras rendered once from their
recorded states (``data/square_image_200_noise0.1_agentview+robot0_eye_in_hand_84px.hdf5``, made on the
first run). A checkpoint is kept every 8 000 steps for the success-vs-training-time curve::

    python recipes/mf_disp_square_image.py --out runs/mf_disp_square_image
    python studies/success_curve.py --run runs/mf_disp_square_image --nfe 1 --episodes 10 --num-envs 2

The budget and the results are in docs/results.md, "Square (images)"."""

from dm1.recipe import main
from dm1.recipe.presets import preset

RECIPE = preset("mf_disp_image", task="square")

if __name__ == "__main__":
    main(RECIPE)
