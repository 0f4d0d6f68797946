"""Executing a policy's action chunks in an env that steps one control step at a time.

dm1 policies write ``"action"`` of shape ``[*B, H, action_dim]`` (a chunk of ``H`` future actions,
normalised). :func:`execute_chunks` wraps such a policy in torchrl's
:class:`~torchrl.modules.MultiStepActorWrapper`: the policy is called at a reset (``"is_init"``) and
then every ``act_steps`` control steps; in between, the wrapper emits the cached chunk's next action as
``"action"`` ``[*B, action_dim]``. Per-env counters make this work in batched envs with partial resets.

The wrapper keeps its state in the tensordict (``"action_orig"`` ``[*B, H, action_dim]``, the cached
chunk, and ``"counter"`` int32 ``[*B, 1]``). A ``ParallelEnv`` only carries keys in its specs from one
step to the next, so :func:`execute_chunks` also returns the env with a ``TensorDictPrimer`` for these
two keys (NaN chunk and zero counter at reset, carried over at each step). The wrapper needs a batched tensordict, so for an
unbatched env (``num_envs=1``) it runs on a batch of one (:class:`_BatchOfOne`).

Why the policy side and not an env transform (``MultiAction``): the env keeps stepping at the control
frequency, so ``StepCounter``, the observation history (``CatFrames``), ``"success"``, episode lengths and
collector frame counts all stay in control steps, exactly as in the demonstrations.
(:class:`~torchrl.envs.transforms.ActionChunkTransform` only builds training targets; on an env it is
a no-op.)
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Unbounded
from torchrl.envs import EnvBase, TensorDictPrimer, TransformedEnv
from torchrl.modules import MultiStepActorWrapper

from dm1.utils.checks import check_range

__all__ = ["CHUNK_CACHE_KEY", "ChunkExecution", "execute_chunks", "probe_chunk_len"]

CHUNK_CACHE_KEY = "action_orig"
"""Where :class:`~torchrl.modules.MultiStepActorWrapper` caches the chunk when it is read from and
executed into the same key (``"action"``)."""


class ChunkExecution(NamedTuple):
    """What :func:`execute_chunks` returns: roll ``actor`` out in ``env``."""

    actor: TensorDictModuleBase
    """Writes one ``"action"`` ``[*B, action_dim]`` per step, calling the policy every ``act_steps``."""
    env: TransformedEnv
    """The given env plus the primer carrying the actor's state (module docstring)."""
    chunk_len: int
    """``H``, the policy's chunk length."""
    act_steps: int
    """Actions executed per chunk."""


class _BatchOfOne(TensorDictModuleBase):
    """Runs ``module`` on ``tensordict.unsqueeze(0)`` and returns the result squeezed back."""

    def __init__(self, module: TensorDictModuleBase) -> None:
        super().__init__()
        self.module = module
        self.in_keys, self.out_keys = module.in_keys, module.out_keys

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self.module(tensordict.unsqueeze(0)).squeeze(0)


def probe_chunk_len(policy: TensorDictModuleBase, env: EnvBase) -> int:
    """The chunk length ``H`` of ``policy``, from one call on ``env``'s zero-filled fake tensordict.

    Raises ``ValueError`` when ``"action"`` is not ``[*env.batch_size, H, action_dim]``.
    """
    batch, action_dim = env.batch_size, env.action_spec.shape[-1]
    with torch.no_grad():
        action = policy(env.fake_tensordict().exclude("next")).get("action")
    if action.ndim != len(batch) + 2 or action.shape[: len(batch)] != batch or action.shape[-1] != action_dim:
        raise ValueError(
            f"the policy's 'action' must be [*B, H, action_dim] with B = {list(batch)} and "
            f"action_dim = {action_dim}; got shape {list(action.shape)}"
        )
    return action.shape[len(batch)]


def execute_chunks(
    policy: TensorDictModuleBase,
    env: EnvBase,
    act_steps: int | None = None,
    chunk_len: int | None = None,
) -> ChunkExecution:
    """``policy`` wrapped to execute ``act_steps`` actions of each chunk before re-planning.

    Args:
        policy: reads the env's observation keys, writes ``"action"`` ``[*B, H, action_dim]``.
        env: the env it will act in (a :func:`~dm1.envs.make_env` env; it is not modified).
        act_steps: actions executed per chunk, in ``[1, H]``; default ``H`` (open loop over the chunk).
        chunk_len: ``H``, as the policy's spec states it (``PolicySpec.chunk_len``, or the
            ``chunk_len`` attribute of a :class:`~dm1.nn.FlowPolicy`); ``None`` asks the policy once
            (:func:`probe_chunk_len`), for modules that do not state it.

    Returns:
        A :class:`ChunkExecution`; roll its ``actor`` out in its ``env``.
    """
    if chunk_len is None:
        chunk_len = getattr(policy, "chunk_len", None) or probe_chunk_len(policy, env)
    act_steps = chunk_len if act_steps is None else act_steps
    check_range("act_steps", act_steps, low=1, high=chunk_len, suffix="(the policy's chunk length)")
    actor = MultiStepActorWrapper(
        policy, n_steps=chunk_len, action_keys=["action"], replan_interval=act_steps
    )
    if CHUNK_CACHE_KEY not in actor.out_keys:
        raise RuntimeError(
            f"MultiStepActorWrapper caches chunks under {actor.out_keys}, not {CHUNK_CACHE_KEY!r}"
        )
    action_spec = env.action_spec
    primer = TensorDictPrimer(
        {
            CHUNK_CACHE_KEY: Unbounded((chunk_len, action_spec.shape[-1]), dtype=action_spec.dtype),
            actor.counter_key: Unbounded((1,), dtype=torch.int32),
        },
        # NaN, not 0, for the cache: at start-up torchrl's Collector keeps a policy output only if it
        # differs from the reset value in *every* element, so a zero-filled cache made it drop any chunk
        # containing a 0 (then executed as zeros with num_envs=1). The policy overwrites it at every reset.
        default_value={CHUNK_CACHE_KEY: float("nan"), actor.counter_key: 0},
        expand_specs=True,
    )
    return ChunkExecution(
        actor if env.batch_size else _BatchOfOne(actor),
        TransformedEnv(env, primer, auto_unwrap=False),
        chunk_len,
        act_steps,
    )
