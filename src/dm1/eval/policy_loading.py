"""Where ``python -m dm1.eval`` gets its policy from.

:func:`load_policy` reads a training checkpoint (``checkpoint.pt`` written by :class:`dm1.train.Trainer`
with a policy spec and normaliser, as the recipes do) and returns the EMA policy with the observation
setup it was trained with. ``--policy module:factory`` is the alternative for policies built in code:
``factory()`` is called without arguments and returns a :class:`LoadedPolicy`.
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence
from dataclasses import dataclass

from tensordict.nn import TensorDictModuleBase

from dm1.eval.evaluate import evaluate
from dm1.eval.results import EvalResult
from dm1.normalize import MinMaxNormalizer

__all__ = ["LoadedPolicy", "load_factory", "load_policy"]


@dataclass
class LoadedPolicy:
    """A policy plus the environment settings it was trained with.

    Attributes:
        policy: TensorDict module reading ``"observation"`` ``[*B, T_obs, obs_dim]`` (and
            ``"<camera>_image"`` ``[*B, T_obs, 3, H, W]`` uint8 for image policies), writing ``"action"``
            ``[*B, H, action_dim]`` in ``[-1, 1]``; optionally with a settable ``steps`` attribute (NFE).
        normalizer: dataset statistics for ``"observation"`` and ``"action"`` (``None``: raw units).
        method: label for the results (e.g. ``"meanflow_disp"``).
        obs, cameras, image_size, obs_horizon: the observation setup (see :func:`dm1.envs.make_env`).
        act_steps: actions executed per chunk (``None``: the whole chunk).
        task: the task it was trained on (``None``: unknown).
    """

    policy: TensorDictModuleBase
    normalizer: MinMaxNormalizer | None = None
    method: str = "unknown"
    obs: str = "low_dim"
    cameras: Sequence[str] | None = None
    image_size: int = 84
    obs_horizon: int = 1
    act_steps: int | None = None
    task: str | None = None

    def resolve_task(self, task: str | None = None) -> str:
        """``task``, or the one the policy was trained on; ``ValueError`` if they differ or neither is known."""
        if task is not None and self.task is not None and task != self.task:
            raise ValueError(f"task {task!r} conflicts with the policy's, which was trained on {self.task!r}")
        if task is None and self.task is None:
            raise ValueError("the policy does not say which task it was trained on: name the task")
        return task or self.task

    def evaluate(
        self, task: str | None = None, act_steps: int | None = None, method: str | None = None, **kwargs
    ) -> EvalResult:
        """:func:`~dm1.eval.evaluate` of the policy with the observation setup it was trained with.

        ``task`` (see :meth:`resolve_task`), ``act_steps`` and ``method`` default to the policy's; other
        keyword arguments (``episodes``, ``num_envs``, ``steps``, ``seed``, ``horizon``, ``out``...) pass on.
        """
        return evaluate(
            self.policy,
            self.resolve_task(task),
            normalizer=self.normalizer,
            obs=self.obs,
            cameras=self.cameras,
            image_size=self.image_size,
            obs_horizon=self.obs_horizon,
            act_steps=self.act_steps if act_steps is None else act_steps,
            method=method or self.method,
            **kwargs,
        )


def load_policy(path: str) -> LoadedPolicy:
    """The EMA policy stored in the training checkpoint at ``path`` (errors: :class:`dm1.train.CheckpointError`)."""
    from dm1.train import load_trained_policy

    trained = load_trained_policy(path)
    recipe = trained.extra.get("recipe", {})
    return LoadedPolicy(
        trained.policy,
        trained.normalizer,
        method=recipe.get("name", trained.spec.sampler),
        obs="image" if trained.spec.cameras else "low_dim",
        cameras=trained.spec.cameras or None,
        image_size=trained.spec.image_size,
        obs_horizon=trained.spec.obs_horizon,
        act_steps=recipe.get("act_steps"),
        task=recipe.get("task", trained.extra.get("meta", {}).get("task")),
    )


def load_factory(spec: str) -> LoadedPolicy:
    """``factory()`` for ``spec = "package.module:factory"``."""
    module_name, sep, attr = spec.partition(":")
    if not sep or not module_name or not attr:
        raise ValueError(f"policy factory must look like 'package.module:factory', got {spec!r}")
    factory = getattr(importlib.import_module(module_name), attr)
    loaded = factory()
    if not isinstance(loaded, LoadedPolicy):
        raise TypeError(f"{spec}() returned {type(loaded).__name__}, expected dm1.eval.LoadedPolicy")
    return loaded
