"""The paper's configurations, once: ``preset(name, task)`` is the :class:`~dm1.recipe.Recipe` that
``recipes/<name>_<task>.py`` runs and that ``python -m dm1.recipe.sweep`` sweeps.

A preset fixes the objective, its dispersion and the NFE it is evaluated at; the task is a parameter (each
preset runs on every task, taking the task's recipe defaults, :attr:`dm1.tasks.TaskSpec.recipes`). Why
each value is what it is: ``docs/results.md``.

- ``mf_disp``: MeanFlow with InfoNCE-L2 on ``time_embed``, ``interval_embed``, ``cond_embed`` (DM1's
  layers) at alpha 0.02, not the paper's 0.5 (against MeanFlow's plain MSE the paper's weight pulls the
  one-step map off its target: "Dispersion on the new learner" in ``studies/history.md``).
- ``mf_cos``: the scale-invariant InfoNCE-cosine variant; ``mf``: no dispersion.
- ``rf`` / ``sc``: the baselines, evaluated up to 128 / 32 NFE; ``sc_*``: ShortCut with each dispersive
  regularizer at the paper's weights.
- ``dp``: Diffusion Policy (DDPM noise prediction on Chi et al.'s temporal U-Net) at its published
  defaults (:data:`DP_DEFAULTS`, a narrower U-Net), evaluated with DDPM at 100 steps and DDIM at 10 and 1;
  ``dp_image``: the same on the image presets' cameras and CNNs (not DP's ResNet-18), batch 64.
- ``mf_disp_image``: 84x84 cameras plus the arms' proprioception (no object state, as robomimic's image
  datasets), with ``mf_disp``'s dispersion (distances in units of the batch spread, so the encoder cannot
  lower it by inflating its output); on Lift one eye-in-hand camera and a ViT (36 patches through a
  32-channel stem), on Can and Square their two cameras and a CNN each; the constant lr 3e-4.
  ``mf_cos_image``: InfoNCE-cosine at the paper's 0.5; ``mf_image`` and ``rf_image``: no dispersion, and
  rectified flow.
"""

from __future__ import annotations

from dataclasses import replace
from difflib import get_close_matches

from dm1.losses import OBJECTIVES, REGULARIZERS
from dm1.nn import VelocityNetConfig
from dm1.recipe.config import (
    QUICK_IMAGE,
    QUICK_LOW_DIM,
    DataConfig,
    EvalConfig,
    ObjectiveConfig,
    Recipe,
    TrainConfig,
)
from dm1.tasks import TASKS, get_task

__all__ = [
    "DP_DEFAULTS",
    "PRESETS",
    "describe",
    "on_task",
    "preset",
]

#: the optimiser image Lift was measured with (constant lr 3e-4); the low-dim schedule is not tried on images
_IMAGE_TRAINING = TrainConfig(lr=3e-4, warmup_steps=0, min_lr_ratio=1.0)
_RF_NFE = (1, 2, 5, 128)
#: an image preset's data on Lift, the setting its fields return to on a task without an entry
_IMAGE_DATA = DataConfig(obs="image", cameras=("robot0_eye_in_hand",), image_size=84)
_SC_NFE = (1, 2, 5, 32)
#: Diffusion Policy's evaluation rows: DDPM over the whole chain, DDIM at 10 and 1 steps
_DP_NFE, _DP_SAMPLERS = (100, 10, 1), ("ddpm", "ddim", "ddim")
#: ``--quick`` for a DP recipe: the low-dim demonstrations, a tenth of the steps (a U-Net step costs ~10x
#: a MeanFlow step), DDIM at 10 steps
_DP_QUICK = QUICK_LOW_DIM | {"train_steps": 300, "nfe": (10,), "samplers": ("ddim",)}


#: Diffusion Policy's published low-dim defaults (Chi et al.'s robomimic configs), held on every task over
#: the task's table: observation history 2, chunks of 16 with 8 executed, the temporal U-Net on the
#: flattened observation history (its global condition), a Mish step embedding of the level ``k + 1``
#: (``time_scale`` 100 on ``t = (k + 1) / 100``), AdamW 1e-4 with betas (0.95, 0.999) and weight decay
#: 1e-6, 500 warm-up steps and a cosine to 0, an EMA of power 0.75 up to 0.9999. Not DP's: the U-Net's
#: width, ``unet_dims`` (32, 64, 128) with 64-wide time features, not (256, 512, 1024) with 256: DP's own
#: costs ~36x a MeanFlow step here (0.05 against 23 steps/s at 1 thread, batch 256) and would train
#: ~1 000 steps in the MF + Disp recipe's time; the narrow one trains 3 600 (``docs/results.md``,
#: "Square: against Diffusion Policy on the same data").
DP_DEFAULTS: dict = {
    "chunk_len": 16,
    "obs_horizon": 2,
    "act_steps": 8,
    "architecture": "unet",
    "unet_dims": (32, 64, 128),
    "cond_hidden": None,
    "embed_activation": "mish",
    "time_dim": 64,
    "time_hidden": 256,
    "time_scale": 100.0,
    "lr": 1e-4,
    "adam_beta1": 0.95,
    "weight_decay": 1e-6,
    "warmup_steps": 500,
    "min_lr_ratio": 0.0,
    "ema_decay": 0.9999,
    "ema_power": 0.75,
}


def _fields_changed_by(family: str, recipe: Recipe) -> dict:
    """``recipe``'s values of the fields some task's ``family`` defaults change (what a task without them
    gets; ``family``: a :class:`~dm1.tasks.TaskRecipes` field)."""
    changed = set().union(*(getattr(spec.recipes, family) for spec in TASKS.values()))
    return {k: v for k, v in recipe.flat().items() if k in changed}


_PER_TASK = _fields_changed_by("low_dim", Recipe("defaults"))
#: an image preset's Lift setting of the fields some task's image defaults change
_IMAGE_PER_TASK = _fields_changed_by("image", Recipe("defaults", data=_IMAGE_DATA, training=_IMAGE_TRAINING))


def on_task(recipe: Recipe, task: str) -> Recipe:
    """``recipe`` on ``task`` (what ``--task`` does): it takes the task's recipe defaults
    (:attr:`dm1.tasks.TaskSpec.recipes`: ``low_dim``, an image recipe ``image``); the fields any task's
    defaults name are reset first (to the parts' defaults; an image recipe: to its Lift setting). A
    Diffusion Policy recipe (objective ``"ddpm"``) then takes :data:`DP_DEFAULTS` and the task's ``dp`` (an
    image recipe: ``dp_image``) on top."""
    recipes = get_task(task).recipes
    recipe = replace(recipe, task=task)
    image = recipe.data.obs != "low_dim"
    if image:
        recipe = recipe.with_(**(_IMAGE_PER_TASK | recipes.image))
    else:
        recipe = recipe.with_(**(_PER_TASK | recipes.low_dim))
    if recipe.objective.objective == "ddpm":
        return recipe.with_(**(DP_DEFAULTS | (recipes.dp_image if image else recipes.dp)))
    return recipe


def _preset(
    name: str,
    objective_name: str,
    nfe=(1, 2, 5),
    task: str = "square",
    quick=QUICK_LOW_DIM,
    samplers=(),
    **objective,
):
    recipe = Recipe(
        name=name,
        task=task,
        objective=ObjectiveConfig(objective=objective_name, **objective),
        evaluation=EvalConfig(nfe=nfe, samplers=samplers),
        quick=quick,
    )
    return on_task(recipe, task)


def _image_preset(name: str, objective_name: str, nfe=(1, 2, 5), samplers=(), **objective) -> Recipe:
    """An image preset on Lift: the ViT network and optimiser of the module docstring (a DP preset then
    takes :data:`DP_DEFAULTS` on top, :func:`on_task`)."""
    quick = QUICK_IMAGE | ({"nfe": (10,), "samplers": ("ddim",)} if samplers else {})
    recipe = Recipe(
        name=name,
        task="lift",
        data=_IMAGE_DATA,
        policy=VelocityNetConfig(vit_stem=32, vit_stride=3),
        objective=ObjectiveConfig(objective=objective_name, **objective),
        training=_IMAGE_TRAINING,
        evaluation=EvalConfig(nfe=nfe, samplers=samplers),
        quick=quick,
    )
    return on_task(recipe, "lift")


#: the dispersion of ``mf_disp`` / ``mf_disp_image`` and of ``mf_cos`` / ``mf_cos_image``
_L2_DISPERSION = {"dispersion": "infonce_l2", "alpha": 0.02}
_COS_DISPERSION = {"dispersion": "infonce_cos", "alpha": 0.5}

#: preset name -> recipe (its ``task`` is the default one; :func:`preset` moves it to another)
PRESETS: dict[str, Recipe] = {
    recipe.name: recipe
    for recipe in (
        _preset("mf", "meanflow"),
        _preset("mf_disp", "meanflow", **_L2_DISPERSION),
        _preset("mf_cos", "meanflow", **_COS_DISPERSION),
        _preset("rf", "reflow", nfe=_RF_NFE),
        _preset("sc", "shortcut", nfe=_SC_NFE),
        _preset("sc_l2", "shortcut", nfe=_SC_NFE, dispersion="infonce_l2", alpha=0.5),
        _preset("sc_cos", "shortcut", nfe=_SC_NFE, dispersion="infonce_cos", alpha=0.5),
        _preset(
            "sc_hinge",
            "shortcut",
            nfe=_SC_NFE,
            dispersion="hinge",
            alpha=0.5,
            dispersion_kwargs={"margin": 2.0},
        ),
        _preset("sc_cov", "shortcut", nfe=_SC_NFE, dispersion="covariance", alpha=0.1),
        _preset("dp", "ddpm", nfe=_DP_NFE, samplers=_DP_SAMPLERS, quick=_DP_QUICK),
        _image_preset("mf_disp_image", "meanflow", **_L2_DISPERSION),
        _image_preset("mf_cos_image", "meanflow", **_COS_DISPERSION),
        _image_preset("mf_image", "meanflow"),
        _image_preset("rf_image", "reflow", nfe=_RF_NFE),
        _image_preset("dp_image", "ddpm", nfe=_DP_NFE, samplers=_DP_SAMPLERS),
    )
}


def describe(recipe: Recipe) -> str:
    """One line saying what a recipe is: objective, regularizer and weight, observations, default task,
    evaluated NFEs; e.g. ``MeanFlowLoss + InfoNCEL2 (alpha 0.02), low-dim observations, task square, NFE 1 2 5``."""
    objective = recipe.objective
    what = OBJECTIVES[objective.objective].__name__
    if objective.dispersion is not None:
        what += f" + {REGULARIZERS[objective.dispersion].__name__} (alpha {objective.alpha:g})"
    data = recipe.data
    seen = (
        "low-dim observations" if data.obs == "low_dim" else f"images ({', '.join(data.cameras)}) + arm state"
    )
    nfe = " ".join(map(str, recipe.evaluation.nfe))
    return f"{what}, {seen}, task {recipe.task}, NFE {nfe}"


def preset(name: str, task: str | None = None) -> Recipe:
    """The preset ``name`` on ``task`` (default: the preset's own); ``ValueError`` with the closest names
    for an unknown one."""
    if name not in PRESETS:
        close = get_close_matches(name, PRESETS, n=3)
        hint = f" (did you mean {', '.join(repr(c) for c in close)}?)" if close else ""
        raise ValueError(f"unknown preset {name!r}{hint}; presets: {sorted(PRESETS)}")
    recipe = PRESETS[name]
    return recipe if task is None else on_task(recipe, task)
