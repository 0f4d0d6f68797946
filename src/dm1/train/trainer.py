"""``Trainer``: optimise any dm1 objective, with checkpoints, exact resume, logs and a NaN guard."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tensordict import TensorDictBase
from torchrl.objectives import LossModule
from tqdm.auto import tqdm

from dm1.train.checkpoint import (
    CheckpointError,
    check_optimizer_state,
    check_weights,
    load_checkpoint,
    save_checkpoint,
)
from dm1.train.config import PRECISIONS, LogConfig, TrainConfig
from dm1.train.ema import EMA
from dm1.train.logs import CSVLog, TensorBoardLog, tensorboard_available
from dm1.train.schedule import warmup_cosine
from dm1.utils.distributed import DistributedContext

__all__ = [
    "FiniteGuard",
    "NonFiniteLossError",
    "TrainResult",
    "Trainer",
    "total_loss",
    "train",
]

CHECKPOINT_NAME = "checkpoint.pt"
#: folder (under ``out_dir``) of the checkpoints kept every ``TrainConfig.keep_every`` steps
SNAPSHOT_DIR = "snapshots"


class NonFiniteLossError(FloatingPointError):
    """A loss term became NaN or inf; the message names the step and the term."""


@dataclass
class TrainResult:
    """What a run returns: the EMA (``None`` without EMA) and the logged rows."""

    ema: EMA | None
    history: list[dict] = field(default_factory=list)


def _to_cpu(state: object) -> object:
    """``state`` with every tensor moved to the CPU (nested dicts and lists)."""
    if isinstance(state, torch.Tensor):
        return state.detach().cpu()
    if isinstance(state, dict):
        return {key: _to_cpu(value) for key, value in state.items()}
    if isinstance(state, (list, tuple)):
        return type(state)(_to_cpu(value) for value in state)
    return state


def _fusable(params: list[torch.Tensor]) -> bool:
    """Whether torch's fused AdamW takes ``params``: floating point, all on one CPU or CUDA device."""
    devices = {p.device for p in params}
    return (
        len(devices) == 1
        and next(iter(devices)).type in ("cpu", "cuda")
        and all(p.is_floating_point() for p in params)
    )


def total_loss(losses: TensorDictBase) -> torch.Tensor:
    """Sum of the ``loss_*`` entries (torchrl's convention)."""
    terms = [v for k, v in losses.items() if isinstance(k, str) and k.startswith("loss")]
    if not terms:
        raise KeyError(f"objective returned no loss_* entries: {list(losses.keys())}")
    return sum(terms)


def _check_finite(losses: TensorDictBase, step: int) -> None:
    for key, value in losses.items():
        if isinstance(key, str) and key.startswith("loss") and not torch.isfinite(value).all():
            raise NonFiniteLossError(f"step {step}: loss term {key!r} is {value.detach().tolist()}")


class FiniteGuard:
    """The NaN guard: :class:`NonFiniteLossError` before a non-finite loss reaches a log or a checkpoint.

    ``deferred=False`` (the CPU): every step's ``loss_*`` terms are checked before its optimizer step, and
    the error names the step and the term. ``deferred=True`` (an accelerator, where reading a value back
    every step would stall the host on the device): each step's verdict is folded into one flag on the
    device, read by :meth:`settle` at every log row and checkpoint, before anything is written; the error
    then names the window of steps. Either way the last checkpoint on disk is the last good one.
    """

    def __init__(self, deferred: bool) -> None:
        self.deferred = deferred
        self._ok: torch.Tensor | None = None
        self._since: int | None = None

    def check(self, losses: TensorDictBase, step: int) -> None:
        """Check (or, deferred, record) the loss terms of ``step`` (the optimizer steps already taken)."""
        if not self.deferred:
            _check_finite(losses, step)
            return
        terms = [v for k, v in losses.items() if isinstance(k, str) and k.startswith("loss")]
        ok = torch.stack([torch.isfinite(v).all() for v in terms]).all()
        self._ok = ok if self._ok is None else self._ok & ok
        self._since = step if self._since is None else self._since

    def settle(self, step: int) -> None:
        """Raise if any step recorded since the last settle had a non-finite term; ``step``: steps taken."""
        if self._ok is not None and not bool(self._ok):
            raise NonFiniteLossError(
                f"steps {self._since}-{step - 1}: a loss term became NaN or inf (checked at log rows and "
                "checkpoints on this device; the last checkpoint on disk is from before them)"
            )
        self._ok = self._since = None


class Trainer:
    """AdamW + warmup/cosine + gradient clipping + EMA of ``objective.velocity_net``.

    Args:
        objective: a dm1 loss (``MeanFlowLoss``, ``ShortCutLoss``, ``ReFlowLoss``, with or without
            ``Dispersion``); its ``velocity_net`` is what the EMA tracks.
        next_batch: returns the next training TensorDict (e.g. ``replay_buffer.sample``).
        config: :class:`~dm1.train.TrainConfig`: the optimisation (its ``batch_size`` and ``seed`` are
            the caller's: ``next_batch`` and the weights come ready made).

    Keyword Args:
        log: :class:`~dm1.train.LogConfig`: log rows, checkpoint interval, progress bar, TensorBoard.
        out_dir: where ``checkpoint.pt`` (every ``log.checkpoint_every`` steps and at the end),
            ``train_log.csv`` and ``tensorboard/`` (:mod:`dm1.train.logs`) go; ``None`` writes nothing.
        batch_generator: the ``torch.Generator`` that ``next_batch`` draws from; its state is
            checkpointed so that a resumed run sees the same batches (replay buffers:
            ``rb.set_rng(generator)``).
        extra_state: plain data saved in every checkpoint (normalisation statistics, dataset meta, the
            policy spec), returned by :meth:`load_extra_state`.
        resume: continue from ``out_dir/checkpoint.pt`` if it exists. The loss sequence of a resumed run
            equals an uninterrupted run's (model, EMA, optimizer, schedule and RNG states are restored).
        device: where the objective trains (it is moved there; each batch too). Default: where the
            objective's parameters already are. Checkpoints hold CPU tensors whatever the device, and the
            CUDA generator's state beside the CPU one when training on CUDA.
        distributed: this process's :class:`~dm1.utils.distributed.DistributedContext` when several
            processes train together (``torchrun``): the objective runs under DDP, ``next_batch`` must
            return this rank's shard, only rank 0 writes checkpoints and logs, and checkpoints record the
            ``world_size`` and every rank's RNG states, so that each rank resumes exactly (a checkpoint
            of another ``world_size`` is refused). Default: one process.

    A NaN or inf loss term raises :class:`NonFiniteLossError` (:class:`FiniteGuard`: on the CPU naming the
    step and the term, before that step's update; on an accelerator at the next log row or checkpoint,
    without a host round trip per step), so the last checkpoint on disk is the last good one.
    """

    def __init__(
        self,
        objective: LossModule,
        next_batch: Callable[[], TensorDictBase],
        config: TrainConfig,
        *,
        log: LogConfig | None = None,
        out_dir: str | os.PathLike | None = None,
        batch_generator: torch.Generator | None = None,
        extra_state: dict | None = None,
        resume: bool = False,
        device: str | torch.device | None = None,
        distributed: DistributedContext | None = None,
    ) -> None:
        first = next(objective.parameters(), None)
        default = first.device if first is not None else torch.device("cpu")
        self.device = torch.device(device) if device is not None else default
        self.objective = objective.to(self.device)
        self.distributed = distributed if distributed is not None else DistributedContext()
        self.model = self.distributed.wrap(self.objective)
        self.next_batch = next_batch
        self.config = config
        self.log_config = log if log is not None else LogConfig()
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.batch_generator = batch_generator
        self.extra_state = extra_state or {}
        self.net = objective.velocity_net
        self.params = [p for p in objective.parameters() if p.requires_grad]
        # fused: one kernel for all parameters (the same update; 4x cheaper than the per-tensor loop here)
        self.optimizer = torch.optim.AdamW(
            self.params,
            lr=config.lr,
            betas=(config.adam_beta1, 0.999),
            weight_decay=config.weight_decay,
            fused=_fusable(self.params),
        )
        self.scheduler = warmup_cosine(
            self.optimizer, config.train_steps, config.warmup_steps, config.min_lr_ratio
        )
        self.ema = (
            EMA(self.net, config.ema_decay, power=config.ema_power) if config.ema_decay is not None else None
        )
        self.finite_guard = FiniteGuard(deferred=self.device.type != "cpu")
        self.step = 0
        #: training wall time so far, over every resumed segment (checkpointed; the log's ``train_s``)
        self.train_seconds = 0.0
        if resume and self.checkpoint_path is not None and self.checkpoint_path.exists():
            self.load(self.checkpoint_path)

    @property
    def checkpoint_path(self) -> Path | None:
        return self.out_dir / CHECKPOINT_NAME if self.out_dir is not None else None

    # -- state ---------------------------------------------------------------------------------------

    def state_dict(self) -> dict:
        """Everything :meth:`load` restores, as CPU tensors (with several processes: a collective)."""
        rng = self._rng_states()
        return _to_cpu(
            {
                "step": self.step,
                "train_seconds": self.train_seconds,
                "model": self.net.state_dict(),
                "ema": self.ema.module.state_dict() if self.ema is not None else None,
                "ema_updates": self.ema.updates if self.ema is not None else 0,
                "optimizer": self.optimizer.state_dict(),
                "scheduler": self.scheduler.state_dict(),
                "rng": rng[0],
                **({"rng_ranks": rng} if len(rng) > 1 else {}),
                "world_size": self.distributed.world_size,
                "extra": self.extra_state,
            }
        )

    def _rng_state(self) -> dict:
        return {
            "torch": torch.get_rng_state(),
            "batch": self.batch_generator.get_state() if self.batch_generator is not None else None,
            **({"cuda": torch.cuda.get_rng_state(self.device)} if self.device.type == "cuda" else {}),
        }

    def _rng_states(self) -> list[dict]:
        """Every rank's RNG states, in rank order (a collective: all ranks call it together)."""
        mine = _to_cpu(self._rng_state())
        if self.distributed.world_size == 1:
            return [mine]
        states: list = [None] * self.distributed.world_size
        torch.distributed.all_gather_object(states, mine)
        return states

    def load(self, path: str | os.PathLike) -> None:
        """Restore everything from a checkpoint written by :meth:`save`."""
        state = load_checkpoint(
            path, required=("step", "model", "optimizer", "scheduler", "rng", "ema", "ema_updates")
        )
        step = state["step"]
        if not isinstance(step, int) or not 0 <= step <= self.config.train_steps:
            raise CheckpointError(
                f"{path}: step {step!r} is not in [0, {self.config.train_steps}] (the run's train_steps)"
            )
        world_size = state.get("world_size", 1)
        if world_size != self.distributed.world_size:
            raise CheckpointError(
                f"{path}: trained by {world_size} process(es), resumed by {self.distributed.world_size}: "
                "the batches and random draws of an exact resume need the same number"
            )
        check_weights(state["model"], path, "model", like=self.net.state_dict())
        if state["ema"] is not None and self.ema is not None:
            check_weights(state["ema"], path, "ema", like=self.ema.module.state_dict())
        _check_counters(path, state)
        check_optimizer_state(state["optimizer"], path)
        try:
            self.net.load_state_dict(state["model"])
            if self.ema is not None:
                if state["ema"] is None:
                    raise CheckpointError(f"{path}: checkpoint has no EMA weights but ema_decay is set")
                self.ema.module.load_state_dict(state["ema"])
                self.ema.updates = int(state["ema_updates"])
            self.optimizer.load_state_dict(state["optimizer"])
        except (RuntimeError, ValueError, KeyError, TypeError, AttributeError) as err:
            raise CheckpointError(f"{path}: checkpoint does not match this model/optimizer: {err}") from err
        try:
            self.scheduler.load_state_dict(state["scheduler"])
            rng = state["rng_ranks"][self.distributed.rank] if world_size > 1 else state["rng"]
            torch.set_rng_state(rng["torch"])
            if self.device.type == "cuda" and "cuda" in rng:
                torch.cuda.set_rng_state(rng["cuda"], self.device)
            if self.batch_generator is not None and rng["batch"] is not None:
                self.batch_generator.set_state(rng["batch"])
        except (RuntimeError, ValueError, KeyError, TypeError, AttributeError) as err:
            raise CheckpointError(
                f"{path}: malformed scheduler or RNG state: {type(err).__name__}: {err}"
            ) from err
        self.step = step
        self.train_seconds = float(state.get("train_seconds", 0.0))  # absent before 2026-12-18
        self.extra_state = state.get("extra", {})

    def load_weights(self, path: str | os.PathLike) -> None:
        """Start from the weights (and EMA weights) of the checkpoint at ``path``, e.g. of a run with another
        configuration; the optimizer, schedule, step and RNG stay fresh (unlike :meth:`load`)."""
        state = load_checkpoint(path, required=("model", "ema"))
        check_weights(state["model"], path, "model", like=self.net.state_dict())
        ema = state["ema"] if state["ema"] is not None else state["model"]
        check_weights(ema, path, "ema", like=self.net.state_dict())
        try:
            self.net.load_state_dict(state["model"])
            if self.ema is not None:
                self.ema.module.load_state_dict(ema)
        except RuntimeError as err:
            raise CheckpointError(f"{path}: its weights do not fit this network: {err}") from err

    def snapshot_path(self, step: int) -> Path | None:
        """Where the kept copy of the checkpoint at ``step`` goes (``TrainConfig.keep_every``)."""
        return self.out_dir / SNAPSHOT_DIR / f"step_{step:07d}.pt" if self.out_dir is not None else None

    def save(self) -> Path | None:
        """Write the checkpoint (and the kept snapshot); rank 0 writes, every rank must call it."""
        if self.checkpoint_path is None:
            return None
        state = self.state_dict()
        if not self.distributed.is_main:
            return None
        keep = self.config.keep_every
        if keep is not None and self.step % keep == 0:
            save_checkpoint(state, self.snapshot_path(self.step))
        return save_checkpoint(state, self.checkpoint_path)

    # -- logs ----------------------------------------------------------------------------------------

    def _open_logs(self) -> list[CSVLog | TensorBoardLog]:
        """The run's logs, opened at the current step (rows an earlier run logged past it are dropped)."""
        if self.out_dir is None or not self.distributed.is_main:
            return []
        logs: list[CSVLog | TensorBoardLog] = [CSVLog(self.out_dir, self.step)]
        tensorboard = self.log_config.tensorboard
        if tensorboard or (tensorboard is None and tensorboard_available()):
            logs.append(TensorBoardLog(self.out_dir, self.step))
        return logs

    # -- loop ----------------------------------------------------------------------------------------

    def run(self, on_log: Callable[[dict], None] | None = None) -> TrainResult:
        """Train from the current step to ``config.train_steps``; returns the EMA and the rows logged now."""
        result = TrainResult(self.ema)
        self.objective.train()
        logs = self._open_logs()
        bar = tqdm(
            total=self.config.train_steps,
            initial=self.step,
            disable=not (self.log_config.progress and self.distributed.is_main),
            desc="train",
        )
        try:
            self._loop(result, logs, bar, on_log)
        finally:
            bar.close()
            for log in logs:
                log.close()
        return result

    def train_step(self) -> TensorDictBase:
        """One optimisation step, what :meth:`run` repeats: the next batch, the objective's losses (under
        autocast at ``config.precision``), the finite check, backward, gradient clipping, AdamW, the
        schedule, ``step + 1`` and the EMA (every ``config.ema_every`` steps). Returns the losses."""
        config = self.config
        with torch.autocast(
            self.device.type, PRECISIONS[config.precision], enabled=config.precision != "fp32"
        ):
            losses = self.model(self.next_batch().to(self.device))
        self.finite_guard.check(losses, self.step)
        self.optimizer.zero_grad(set_to_none=True)
        total_loss(losses).backward()
        if config.grad_clip is not None:
            torch.nn.utils.clip_grad_norm_(self.params, config.grad_clip)
        self.optimizer.step()
        self.scheduler.step()
        self.step += 1
        if self.ema is not None and self.step % config.ema_every == 0:
            self.ema.update(self.net)
        return losses

    def _loop(
        self,
        result: TrainResult,
        logs: list[CSVLog | TensorBoardLog],
        bar: tqdm,
        on_log: Callable[[dict], None] | None,
    ) -> None:
        config, every = self.config, self.log_config
        start, tic, before = self.step, time.perf_counter(), self.train_seconds
        saved_at = tic
        while self.step < config.train_steps:
            losses = self.train_step()
            bar.update(1)
            now = time.perf_counter()
            self.train_seconds = before + now - tic
            keep = config.keep_every is not None and self.step % config.keep_every == 0
            due = every.checkpoint_minutes is not None and now - saved_at >= 60 * every.checkpoint_minutes
            save = keep or due or self.step % every.checkpoint_every == 0 or self.step == config.train_steps
            log = self.step % every.log_every == 0 or self.step == config.train_steps
            if log or save:
                self.finite_guard.settle(self.step)
            if log:
                rate = (self.step - start) / max(time.perf_counter() - tic, 1e-9)
                row = {
                    "step": self.step,
                    "lr": self.scheduler.get_last_lr()[0],
                    "steps_per_s": rate,
                    "train_s": self.train_seconds,
                }
                row.update({k: float(v.detach()) for k, v in losses.items() if v.numel() == 1})
                result.history.append(row)
                for log in logs:
                    log.append(row)
                bar.set_postfix(loss=f"{float(total_loss(losses).detach()):.4f}", it_s=f"{rate:.1f}")
                if on_log is not None:
                    on_log(row)
            if save:
                self.save()
                saved_at = time.perf_counter()

    @staticmethod
    def load_extra_state(path: str | os.PathLike) -> dict:
        """The ``extra_state`` stored in a checkpoint (normaliser, meta, policy spec...)."""
        return load_checkpoint(path, required=("extra",))["extra"]


def train(
    objective: LossModule,
    next_batch: Callable[[], TensorDictBase],
    config: TrainConfig,
    *,
    log: LogConfig | None = None,
    on_log: Callable[[dict], None] | None = None,
) -> TrainResult:
    """One in-memory run of :class:`Trainer` (no checkpoints)."""
    return Trainer(objective, next_batch, config, log=log).run(on_log)


def _check_counters(path, state: dict) -> None:
    """What an exact resume needs beyond shapes: after ``step > 0`` optimiser steps the optimiser has
    state (else Adam would restart without a word), the schedule has taken as many steps, and the EMA has
    averaged at most that many."""
    step = state["step"]
    optimizer = state["optimizer"]
    if step > 0 and not (isinstance(optimizer, dict) and optimizer.get("state")):
        raise CheckpointError(f"{path}: step {step} but the optimizer state is empty (Adam would restart)")
    last = state["scheduler"].get("last_epoch") if isinstance(state["scheduler"], dict) else None
    if last != step:
        raise CheckpointError(f"{path}: the schedule is at step {last!r}, the checkpoint at step {step}")
    try:
        updates = int(state["ema_updates"])
    except (TypeError, ValueError, RuntimeError):
        updates = None
    if updates is None or not 0 <= updates <= step:
        raise CheckpointError(f"{path}: {state['ema_updates']!r} EMA updates after {step} steps")
