"""Several processes with ``torch.distributed`` (launched by ``torchrun``): training with the objective
wrapped in :class:`~torch.nn.parallel.DistributedDataParallel`, and evaluation with the envs shared
among the ranks (:func:`dm1.eval.evaluate` with ``distributed=``).

``torchrun --nproc-per-node N script.py`` starts ``N`` processes with ``RANK``, ``WORLD_SIZE`` and
``LOCAL_RANK`` in their environment; :meth:`DistributedContext.from_env` joins the process group they
form (gloo on CPU, NCCL on CUDA) and :meth:`DistributedContext.wrap` puts the objective under DDP.

Why the whole objective and not the network: DDP averages the gradients of the parameters used by the
pass that carries the gradient, and nothing else. MeanFlow's target is computed inside the objective
without gradient (the hand-written JVP reuses the activations of that same pass; the
``torch.func.jvp`` fallback runs the network under ``torch.no_grad()``), so it triggers no gradient hook
and no second all-reduce; dispersion hooks sit on the network's layers and see the pass that carries
the gradient; :func:`dm1.losses.dispersion_hooks.gather_batch` gives every rank's regularizer the global batch.
With equal shards and ``reduction="mean"`` the averaged gradient is the single-process gradient of the
global batch (``tests/test_distributed.py``).
"""

from __future__ import annotations

import os
import weakref
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

__all__ = ["DistributedContext"]

#: the DDP wrappers :meth:`DistributedContext.wrap` made, whose reducers :meth:`DistributedContext.close` releases
_WRAPPED: weakref.WeakSet[nn.parallel.DistributedDataParallel] = weakref.WeakSet()


def _release_reducers() -> None:
    """Drop each DDP wrapper's C++ reducer (and the DDP logger that shares it) while the process group
    is still registered. A reducer that outlives ``destroy_process_group`` drops the group's last
    reference in its own destructor, which holds the GIL, and the gloo group's destructor then joins its
    worker thread, which may still be freeing the last barrier's work and need the GIL: a deadlock
    (caught in gdb here: one rank of ``tests/test_distributed.py`` hung in ``~Reducer`` ->
    ``~ProcessGroupGloo`` -> ``thread::join`` while its ``pt_gloo_runloop`` thread waited for the GIL in
    ``~AsyncBarrierWork``). Training is over when this runs; the wrappers cannot train after it."""
    for wrapped in list(_WRAPPED):
        wrapped.logger = None
        wrapped.reducer = None
    _WRAPPED.clear()


@dataclass(frozen=True)
class DistributedContext:
    """This process's place among the training processes (one process: rank 0 of 1).

    Attributes:
        rank: global rank; rank 0 writes checkpoints, logs and MCAP.
        world_size: number of processes.
        local_rank: rank on this machine (the CUDA device index on GPU machines).
    """

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        """Whether this is rank 0, the process that writes."""
        return self.rank == 0

    @staticmethod
    def rank_from_env() -> int:
        """This process's global rank as ``torchrun`` sets it (0 without ``torchrun``), without joining
        the process group."""
        return int(os.environ.get("RANK", "0"))

    @classmethod
    def from_env(cls, backend: str | None = None) -> DistributedContext:
        """The context ``torchrun`` describes in the environment, joining its process group when there
        are several processes (``backend``: default NCCL when CUDA is available, else gloo); one process
        without ``torchrun``."""
        world_size = int(os.environ.get("WORLD_SIZE", "1"))
        context = cls(
            rank=cls.rank_from_env(),
            world_size=world_size,
            local_rank=int(os.environ.get("LOCAL_RANK", "0")),
        )
        if world_size > 1 and not torch.distributed.is_initialized():
            default = "nccl" if torch.cuda.is_available() else "gloo"
            torch.distributed.init_process_group(backend or default)
        return context

    def wrap(self, objective: nn.Module) -> nn.Module:
        """``objective`` under DDP with several processes (its parameters are broadcast from rank 0, so
        every rank starts from the same weights), else ``objective`` itself."""
        if self.world_size == 1:
            return objective
        device = next(objective.parameters()).device
        device_ids = [device.index] if device.type == "cuda" else None
        wrapped = nn.parallel.DistributedDataParallel(objective, device_ids=device_ids)
        _WRAPPED.add(wrapped)
        return wrapped

    def barrier(self) -> None:
        """Wait for every rank (nothing with one process)."""
        if self.world_size > 1:
            torch.distributed.barrier()

    def close(self) -> None:
        """Leave the process group, after every rank got here (a rank that left early can take the
        rendezvous store with it while another still needs it to shut down)."""
        if self.world_size > 1 and torch.distributed.is_initialized():
            torch.distributed.barrier()
            _release_reducers()
            torch.distributed.destroy_process_group()

    def shard(self, batch_size: int) -> slice:
        """The rows of a global batch of ``batch_size`` that this rank trains on (equal shards)."""
        if batch_size % self.world_size:
            raise ValueError(f"batch size {batch_size} is not divisible by {self.world_size} processes")
        per_rank = batch_size // self.world_size
        return slice(self.rank * per_rank, (self.rank + 1) * per_rank)

    def owned(self, indices: Sequence[int]) -> list[int]:
        """This rank's share of ``indices``, dealt round robin (rank ``r`` takes items ``r, r + N, ...``);
        a rank gets none when there are fewer items than ranks."""
        return list(indices[self.rank :: self.world_size])

    def all_gather_object(self, obj: Any) -> list[Any]:
        """Every rank's picklable ``obj``, in rank order, on every rank (``[obj]`` with one process).

        Runs over gloo whatever the training backend (a separate gloo group under NCCL), so CPU objects
        such as evaluation rollouts travel without a GPU copy.
        """
        if self.world_size == 1:
            return [obj]
        group = (
            None if torch.distributed.get_backend() == "gloo" else torch.distributed.new_group(backend="gloo")
        )
        gathered: list[Any] = [None] * self.world_size
        torch.distributed.all_gather_object(gathered, obj, group=group)
        return gathered
