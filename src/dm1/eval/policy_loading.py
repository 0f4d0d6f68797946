"""Where ``python -m dm1.eval`` gets its policy from.

:func:`load_policy` reads a training checkpoint (``checkpoint.pt`` written by :class:`dm1.train.Trainer`
with a policy spec and normaliser, as the recipes do) and returns the EMA policy with its spec, the
contract its evaluation is built from (task, observation setup, chunk length, executed steps). ``--policy module:factory`` is the alternative for policies built in code:
``factory()`` is called without arguments and returns a :class:`LoadedPolicy`.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

from tensordict.nn import TensorDictModuleBase

from dm1.data.normalize import MinMaxNormalizer
from dm1.data.robomimic_file import file_obs_key
from dm1.envs.tasks import get_task
from dm1.eval.evaluate import evaluate
from dm1.eval.results import EvalResult
from dm1.nn import PolicySpec

__all__ = ["LoadedPolicy", "check_obs_keys", "load_factory", "load_policy"]


@dataclass
class LoadedPolicy:
    """A policy plus its contract (:class:`~dm1.nn.PolicySpec`), from which its evaluation is set up.

    Attributes:
        policy: TensorDict module reading ``"observation"`` ``[*B, T_obs, obs_dim]`` (and
            ``"<camera>_image"`` ``[*B, T_obs, 3, H, W]`` uint8 for image policies), writing ``"action"``
            ``[*B, chunk_len, action_dim]`` in ``[-1, 1]``; optionally with a settable ``nfe`` attribute.
        spec: the contract: task, method label, observation setup (``obs_horizon``, ``cameras``,
            ``image_size``), ``chunk_len``, ``act_steps``. A policy built in code states at least
            ``PolicySpec(chunk_len, action_dim, obs_dim, task=..., method=...)``.
        normalizer: dataset statistics for ``"observation"`` and ``"action"`` (``None``: raw units).
    """

    policy: TensorDictModuleBase
    spec: PolicySpec
    normalizer: MinMaxNormalizer | None = None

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

    def evaluate(
        self, task: str | None = None, act_steps: int | None = None, method: str | None = None, **kwargs
    ) -> EvalResult:
        """:func:`~dm1.eval.evaluate` of the policy in the setup its spec states.

        ``task`` (see :meth:`resolve_task`), ``act_steps`` and ``method`` default to the spec's; other
        keyword arguments (``episodes``, ``num_envs``, ``nfe``, ``seed``, ``max_episode_steps``, ``out``...)
        pass on.
        """
        spec, task = self.spec, self.resolve_task(task)
        check_obs_keys(spec, task)
        return evaluate(
            self.policy,
            task,
            normalizer=self.normalizer,
            obs=spec.obs,
            cameras=list(spec.cameras) or None,
            image_size=spec.image_size,
            obs_horizon=spec.obs_horizon,
            chunk_len=spec.chunk_len,
            act_steps=spec.act_steps if act_steps is None else act_steps,
            method=method or self.method,
            **kwargs,
        )


def check_obs_keys(spec: PolicySpec, task: str) -> None:
    """``ValueError`` naming both when the policy was trained on other low-dim observation keys (or
    another order) than the env of ``task`` concatenates into ``"observation"``; a spec without
    ``obs_keys`` is not checked."""
    env_keys = tuple(file_obs_key(key) for key in get_task(task).low_dim_keys)
    if spec.obs_keys and tuple(spec.obs_keys) != env_keys:
        raise ValueError(
            f"the policy reads observation keys {list(spec.obs_keys)}, but the {task!r} env gives "
            f"{list(env_keys)}: it was trained on another observation layout"
        )


def load_policy(path: str) -> LoadedPolicy:
    """The EMA policy stored in the training checkpoint at ``path`` with its spec and normaliser
    (errors: :class:`dm1.train.CheckpointError`)."""
    from dm1.train import load_trained_policy

    trained = load_trained_policy(path)
    return LoadedPolicy(trained.policy, trained.spec, trained.normalizer)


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
