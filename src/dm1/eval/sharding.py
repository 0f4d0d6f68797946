"""Gathering the env rollouts of an evaluation sharded over the ranks of a ``torch.distributed`` group.

Each rank rolls out its own envs (:meth:`dm1.utils.distributed.DistributedContext.owned`) and
:func:`gather_rollouts` puts every rank's rollouts, in env order, on every rank. The rollouts' start and
end times are made relative to a moment all ranks share (just after a barrier), so that throughput over
the collection windows can be computed across machines whose monotonic clocks are unrelated.

A rank that fails does not leave the others waiting: its error travels in the same gather, and every
rank raises :class:`ShardedEvaluationError` naming the failing rank, its envs and their seeds. (A rank
that dies outright is caught by the process group's timeout.)
"""

from __future__ import annotations

import dataclasses
import time
import traceback
from collections.abc import Callable, Sequence

from dm1.eval.rollout import EnvRollout
from dm1.utils.distributed import DistributedContext

__all__ = ["ShardedEvaluationError", "gather_rollouts"]


class ShardedEvaluationError(RuntimeError):
    """A rank of a sharded evaluation failed; raised on every rank, naming that rank, its envs and seeds."""


def gather_rollouts(
    distributed: DistributedContext,
    envs: Sequence[int],
    seeds: Sequence[int],
    roll_out: Callable[[], list[EnvRollout]],
) -> list[EnvRollout]:
    """Every rank's rollouts in env order, on every rank.

    ``envs``: the env indices this rank rolls out; ``roll_out()`` returns their rollouts in that order.
    ``seeds``: all envs' seeds (for the error message). With one process, ``roll_out()`` itself (and its
    errors as they are).
    """
    if distributed.world_size == 1:
        return roll_out()
    distributed.barrier()  # every rank's clock origin is taken at (nearly) the same moment
    origin = time.monotonic()
    try:
        shard = ("ok", [_relative_to(rollout, origin) for rollout in roll_out()])
        failure = None
    except Exception as err:
        shard, failure = ("error", traceback.format_exc()), err
    gathered = distributed.all_gather_object((list(envs), shard))
    for rank, (rank_envs, (kind, payload)) in enumerate(gathered):
        if kind == "error":
            rank_seeds = [seeds[i] for i in rank_envs]
            raise ShardedEvaluationError(
                f"sharded evaluation failed on rank {rank} of {distributed.world_size} "
                f"(envs {rank_envs}, seeds {rank_seeds}):\n{payload}"
            ) from failure
    by_env = {
        i: rollout
        for rank_envs, (_, rollouts) in gathered
        for i, rollout in zip(rank_envs, rollouts, strict=True)
    }
    return [by_env[i] for i in sorted(by_env)]


def _relative_to(rollout: EnvRollout, origin: float) -> EnvRollout:
    return dataclasses.replace(rollout, start=rollout.start - origin, end=rollout.end - origin)
