"""A trained policy from a checkpoint (no dataset or training code needed): :func:`load_policy` returns
the :class:`LoadedPolicy`; :func:`save_policy_checkpoint` writes the inference-only file."""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from pathlib import Path

from tensordict.nn import TensorDictModuleBase

from dm1.data.normalize import MinMaxNormalizer
from dm1.nn import PolicySpec, build_policy, build_velocity_net
from dm1.nn.net_config import RENAMED_FIELDS
from dm1.train.checkpoint import CheckpointError, check_weights, load_checkpoint, save_checkpoint

__all__ = [
    "POLICY_ENTRIES",
    "RENAMED_RECIPE_FIELDS",
    "LoadedPolicy",
    "load_policy",
    "recipe_fields_now",
    "save_policy_checkpoint",
    "stored_spec",
]

#: the ``extra`` entries an inference-only checkpoint keeps (what the policy and its evaluation need,
#: and where it came from)
POLICY_ENTRIES = ("policy_spec", "normalizer", "recipe", "data", "init_from")

#: :class:`~dm1.nn.PolicySpec` fields under their names of checkpoints written before 2026-12-16
_LEGACY_SPEC_NAMES = {"horizon": "chunk_len", "steps": "nfe"}
#: recipe fields under the names that checkpoints written before 2026-12-25 store -> their names now
RENAMED_RECIPE_FIELDS = RENAMED_FIELDS | {"method": "objective"}


def recipe_fields_now(stored: dict) -> dict:
    """A checkpoint's stored ``recipe.flat()`` under today's names: the fields of
    :data:`RENAMED_RECIPE_FIELDS`, and the objective's value (:data:`dm1.losses.RENAMED_OBJECTIVES`)."""
    from dm1.losses import RENAMED_OBJECTIVES

    now = {RENAMED_RECIPE_FIELDS.get(k, k): v for k, v in stored.items()}
    if isinstance(now.get("objective"), str):
        now["objective"] = RENAMED_OBJECTIVES.get(now["objective"], now["objective"])
    return now


@dataclass
class LoadedPolicy:
    """A policy plus its contract, from which its evaluation is set up (:meth:`dm1.eval.EvalSetup.for_policy`).

    Attributes:
        policy: TensorDict module reading ``"observation"`` ``[*B, T_obs, obs_dim]`` (and
            ``"<camera>_image"`` ``[*B, T_obs, 3, H, W]`` uint8 for image policies), writing ``"action"``
            ``[*B, chunk_len, action_dim]`` in ``[-1, 1]``; optionally with a settable ``nfe`` attribute.
        spec: the contract (:class:`~dm1.nn.PolicySpec`): task, method label, observation setup
            (``obs_horizon``, ``cameras``, ``image_size``), ``chunk_len``, ``act_steps``. A policy built in
            code states at least ``PolicySpec(chunk_len, action_dim, obs_dim, task=..., method=...)``.
        normalizer: dataset statistics for ``"observation"`` and ``"action"`` (``None``: raw units).
        extra: what a checkpoint stores beside the weights (recipe, dataset, provenance); empty for a
            policy built in code.
    """

    policy: TensorDictModuleBase
    spec: PolicySpec
    normalizer: MinMaxNormalizer | None = None
    extra: dict = field(default_factory=dict)

    @property
    def method(self) -> str:
        """The label in results (``"unknown"`` when the spec does not say)."""
        return self.spec.method or "unknown"

    def resolve_task(self, task: str | None = None) -> str:
        """``task``, or the one the policy was trained on; ``ValueError`` if they differ or neither is known."""
        if task is not None and self.spec.task is not None and task != self.spec.task:
            raise ValueError(
                f"task {task!r} conflicts with the policy's, which was trained on {self.spec.task!r}"
            )
        if task is None and self.spec.task is None:
            raise ValueError("the policy does not say which task it was trained on: name the task")
        return task or self.spec.task


def stored_spec(extra: dict) -> dict:
    """The policy spec a checkpoint's extra state stores, as :meth:`PolicySpec.from_dict` reads it.

    Checkpoints written before the spec carried the whole contract (2026-12-16) name ``chunk_len`` and
    ``nfe`` ``horizon`` and ``steps``, and keep the task, label and executed steps in the recipe entry
    and the observation keys in the dataset's ``meta``: those are moved into the spec here.
    """
    spec = dict(extra["policy_spec"])
    if not any(old in spec for old in _LEGACY_SPEC_NAMES):
        return spec
    spec = {_LEGACY_SPEC_NAMES.get(k, k): v for k, v in spec.items()}
    recipe, meta = extra.get("recipe") or {}, extra.get("meta") or {}
    spec.setdefault("task", recipe.get("task", meta.get("task")))
    spec.setdefault("method", recipe.get("name"))
    spec.setdefault("act_steps", recipe.get("act_steps"))
    spec.setdefault("obs_keys", meta.get("obs_keys", []))
    return spec


def load_policy(path: str | os.PathLike, use_ema: bool = True) -> LoadedPolicy:
    """The (EMA, by default) policy of a checkpoint written by :class:`~dm1.train.Trainer` with
    ``extra_state={"policy_spec": spec.to_dict(), "normalizer": normalizer.state(), ...}``, or of an
    inference-only one written by :func:`save_policy_checkpoint`.

    Raises :class:`CheckpointError` naming the file for what would otherwise run wrong without a word:
    no EMA weights when ``use_ema`` (``use_ema=False`` reads the raw weights deliberately), no normaliser
    (the policy would act in raw units), weights that are not finite, or a spec the weights do not fit.
    """
    state = load_checkpoint(path, required=("ema" if use_ema else "model", "extra"))
    extra = state["extra"]
    if not isinstance(extra, dict) or "policy_spec" not in extra:
        raise CheckpointError(f"{path}: checkpoint has no 'policy_spec' in its extra state")
    if use_ema and state["ema"] is None:
        raise CheckpointError(
            f"{path}: checkpoint has no EMA weights (load_policy(use_ema=False) for the raw ones)"
        )
    if not extra.get("normalizer"):
        raise CheckpointError(
            f"{path}: checkpoint has no normaliser; the policy's actions would be in raw units"
        )
    weights = state["ema"] if use_ema else state["model"]
    try:
        spec = PolicySpec.from_dict(stored_spec(extra))
        normalizer = MinMaxNormalizer.from_state(extra["normalizer"])
        normalizer.check_shapes(observation=(spec.obs_dim,), action=(spec.action_dim,))
        net = build_velocity_net(spec)
    except (TypeError, ValueError, KeyError) as err:
        raise CheckpointError(
            f"{path}: malformed policy_spec or normalizer: {type(err).__name__}: {err}"
        ) from err
    check_weights(weights, path, "ema" if use_ema else "model", like=net.state_dict())
    _check_consistent_with_recipe(path, spec, extra.get("recipe"))
    try:
        net.load_state_dict(weights)
    except RuntimeError as err:
        raise CheckpointError(f"{path}: weights do not match the stored policy spec: {err}") from err
    return LoadedPolicy(build_policy(spec, net).eval(), spec, normalizer, extra)


def _check_consistent_with_recipe(path, spec: PolicySpec, recipe: dict | None) -> None:
    """The spec's sampler is the one its recipe's objective trains for, and its method label is the
    recipe's name (a MeanFlow net sampled with Euler, or results labelled with another method, are refused)."""
    if not isinstance(recipe, dict):
        return  # inference-only or hand-written checkpoints carry no recipe
    from dm1.losses import OBJECTIVES

    objective = recipe_fields_now(recipe).get("objective")
    if (
        isinstance(objective, str)
        and objective in OBJECTIVES
        and OBJECTIVES[objective].default_sampler != spec.sampler
    ):
        raise CheckpointError(
            f"{path}: the spec's sampler {spec.sampler!r} is not the one objective {objective!r} trains "
            f"for ({OBJECTIVES[objective].default_sampler!r})"
        )
    if recipe.get("name") is not None and spec.method is not None and spec.method != recipe["name"]:
        raise CheckpointError(
            f"{path}: the spec's method label {spec.method!r} is not its recipe's name {recipe['name']!r}"
        )
    if recipe.get("task") is not None and spec.task != recipe["task"]:
        raise CheckpointError(f"{path}: the spec's task {spec.task!r} is not its recipe's {recipe['task']!r}")
    if spec.task is not None and spec.obs_keys:  # a recipe reads its task's keys, in the task's order
        from dm1.data.robomimic_file import file_obs_key
        from dm1.tasks import get_task

        try:
            task_keys = tuple(file_obs_key(key) for key in get_task(spec.task).observation_keys(spec.obs))
        except KeyError as err:
            raise CheckpointError(f"{path}: {err.args[0]}") from None
        if tuple(spec.obs_keys) != task_keys:
            raise CheckpointError(
                f"{path}: the spec's observation keys {list(spec.obs_keys)} are not those its recipe "
                f"trained on, task {spec.task!r}'s {list(task_keys)}"
            )


def save_policy_checkpoint(
    source: str | os.PathLike,
    path: str | os.PathLike,
    info: dict | None = None,
    act_steps: int | None = None,
) -> Path:
    """Write the inference-only checkpoint of the training checkpoint ``source`` to ``path`` (atomically):
    its EMA weights, step, the :data:`POLICY_ENTRIES` of its extra state and ``info`` (plain data, e.g.
    where it was published), and no raw weights, optimizer, schedule or RNG states. It loads like a
    training checkpoint with :func:`load_policy` (``python -m dm1.eval --checkpoint``), with
    ``torch.load(weights_only=True)``; ``load_policy(use_ema=False)`` and ``--resume`` refuse it.

    ``source`` is checked first as :func:`load_policy` checks it (spec, normaliser, finite
    weights that fit), so a file that would not evaluate is never written. ``act_steps`` replaces the
    spec's (how many actions of a chunk the policy is published to execute; evaluation only, the
    weights do not depend on it)."""
    trained = load_policy(source)
    state = load_checkpoint(source, required=("ema", "extra"))
    extra = {key: state["extra"][key] for key in POLICY_ENTRIES if key in state["extra"]}
    if act_steps is not None:
        spec = replace(trained.spec, act_steps=act_steps)  # validated against chunk_len by PolicySpec
        extra["policy_spec"] = spec.to_dict()
    return save_checkpoint(
        {"step": state.get("step"), "ema": state["ema"], "extra": extra, "info": info or {}}, path
    )
