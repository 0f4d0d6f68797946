"""``--resume`` checks: a run continues only the checkpoint of the same configuration and data."""

from __future__ import annotations

import json
from pathlib import Path

import torch

from dm1.nn import PolicySpec
from dm1.recipe.config import FIELD_DEFAULTS, Recipe
from dm1.train.inference_checkpoint import recipe_fields_now, stored_spec
from dm1.train.trainer import CHECKPOINT_NAME

__all__ = ["RESUMABLE_CHANGES", "RecipeError", "check_resume", "check_same_run"]

#: recipe fields a ``--resume`` may change: they act after training (evaluation, logs) or extend it
RESUMABLE_CHANGES = frozenset(
    {
        "train_steps",
        "keep_every",
        "nfe",
        "samplers",
        "eval_episodes",
        "max_episode_steps",
        "num_envs",
        "eval_seed",
        "mcap_episodes",
        "heartbeat_timeout_s",
        "quick",
    }
)


class RecipeError(ValueError):
    """A recipe cannot run as asked (a ``--resume`` that does not match its checkpoint, ...)."""


def check_resume(recipe: Recipe, out: Path) -> None:
    """Raise :class:`RecipeError` unless ``out`` holds a checkpoint of the same configuration as ``recipe``
    (fields outside :data:`RESUMABLE_CHANGES`), naming the differing fields and both values."""
    from dm1.train import load_checkpoint

    path = out / CHECKPOINT_NAME
    if not path.exists():
        raise RecipeError(f"--resume: no checkpoint {path} (leave out --resume to start fresh)")
    stored = load_checkpoint(path, required=("extra",))["extra"].get("recipe")
    if not isinstance(stored, dict):
        raise RecipeError(f"--resume: {path} stores no recipe configuration")
    asked = json.loads(json.dumps(recipe.flat()))
    # a field added after the checkpoint was written held its default then
    stored = json.loads(json.dumps(FIELD_DEFAULTS)) | recipe_fields_now(stored)
    differ = [
        f"{name}: checkpoint {stored.get(name)!r}, asked {value!r}"
        for name, value in asked.items()
        if name not in RESUMABLE_CHANGES and stored.get(name) != value
    ]
    if differ:
        raise RecipeError(
            f"--resume: {path} was trained with another configuration ({'; '.join(differ)}); "
            "use another --out, or the same settings"
        )


def check_same_run(checkpoint: Path, extra: dict) -> None:
    """:class:`RecipeError` unless ``checkpoint`` was trained on the same data (fingerprint) and stores the
    same policy spec and normaliser as this run computes afresh, so that a damaged entry
    is refused rather than copied into every later checkpoint."""
    from dm1.train import load_checkpoint

    if not checkpoint.exists():
        return
    stored = load_checkpoint(checkpoint, required=("extra",))["extra"]
    if not isinstance(stored, dict) or stored.get("data") != extra["data"]:
        found = stored.get("data") if isinstance(stored, dict) else None
        raise RecipeError(
            f"--resume: {checkpoint} was trained on other demonstrations (checkpoint: {found}, now: "
            f"{extra['data']}); use another --out, or the same file"
        )

    def comparable(entries: dict) -> dict:  # the default NFE may change on resume (RESUMABLE_CHANGES)
        spec = entries.get("policy_spec")
        if isinstance(spec, dict):
            try:  # fields added since the checkpoint was written take their defaults
                spec = PolicySpec.from_dict(stored_spec(entries)).to_dict()
            except (TypeError, ValueError, KeyError):
                pass  # malformed: compared as stored, and refused
            spec = {k: v for k, v in spec.items() if k != "nfe"}
        return {"policy_spec": spec, "normalizer": entries.get("normalizer")}

    now, then = comparable(extra), comparable(stored)
    differ = [key for key in now if not _same(then[key], now[key])]
    if differ:
        raise RecipeError(
            f"--resume: {checkpoint} stores a {', '.join(differ)} that differs from the one this configuration "
            "and data give (a damaged or edited checkpoint); use another --out"
        )


def _same(a, b) -> bool:
    """Equality of nested plain values and tensors."""
    if isinstance(a, torch.Tensor) or isinstance(b, torch.Tensor):
        return isinstance(a, torch.Tensor) and isinstance(b, torch.Tensor) and torch.equal(a, b)
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b
