"""``train``: optimise any dm1 objective on batches from a callable or a torchrl replay buffer."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from tensordict import TensorDictBase
from torchrl.objectives import LossModule
from tqdm.auto import tqdm

from dm1.train.ema import EMA
from dm1.train.schedule import warmup_cosine

__all__ = ["NonFiniteLossError", "TrainConfig", "TrainResult", "total_loss", "train"]


class NonFiniteLossError(FloatingPointError):
    """A loss term became NaN or inf; the message names the step and the term."""


@dataclass
class TrainConfig:
    """Optimisation settings (DM1's defaults where the paper gives them).

    Attributes:
        steps: gradient steps.
        lr: AdamW learning rate. Defaults to ``1e-4``.
        weight_decay: Defaults to ``1e-6``.
        warmup_steps: linear warmup. Defaults to ``100``.
        min_lr_ratio: cosine floor relative to ``lr``. Defaults to ``0.1``.
        grad_clip: max global gradient norm (``None``: off). Defaults to ``1.0``.
        ema_decay: EMA decay (``None``: no EMA). Defaults to ``0.995``.
        ema_every: EMA update interval in steps. Defaults to ``1``.
        log_every: steps between log rows. Defaults to ``50``.
        progress: show a progress bar. Defaults to ``False``.
    """

    steps: int
    lr: float = 1e-4
    weight_decay: float = 1e-6
    warmup_steps: int = 100
    min_lr_ratio: float = 0.1
    grad_clip: float | None = 1.0
    ema_decay: float | None = 0.995
    ema_every: int = 1
    log_every: int = 50
    progress: bool = False

    def __post_init__(self) -> None:
        if self.steps < 1 or self.lr <= 0 or self.log_every < 1 or self.ema_every < 1:
            raise ValueError(f"invalid TrainConfig: {self}")


@dataclass
class TrainResult:
    """What :func:`train` returns: the EMA (``None`` without EMA) and the logged rows."""

    ema: EMA | None
    history: list[dict] = field(default_factory=list)


def total_loss(losses: TensorDictBase) -> torch.Tensor:
    """Sum of the ``loss_*`` entries (torchrl's convention); raises if any is NaN/inf."""
    terms = {k: v for k, v in losses.items() if isinstance(k, str) and k.startswith("loss")}
    if not terms:
        raise KeyError(f"objective returned no loss_* entries: {list(losses.keys())}")
    return sum(terms.values())


def _check_finite(losses: TensorDictBase, step: int) -> None:
    for key, value in losses.items():
        if isinstance(key, str) and key.startswith("loss") and not torch.isfinite(value).all():
            raise NonFiniteLossError(f"step {step}: loss term {key!r} is {value.item()}")


def train(
    objective: LossModule,
    next_batch: Callable[[], TensorDictBase],
    config: TrainConfig,
    *,
    on_log: Callable[[dict], None] | None = None,
) -> TrainResult:
    """Run ``config.steps`` AdamW steps of ``objective`` on ``next_batch()`` (e.g. ``replay_buffer.sample``).

    Uses a warmup + cosine schedule, gradient clipping and an EMA of ``objective.velocity_net``. Every
    ``log_every`` steps a row ``{step, lr, loss terms..., steps_per_s}`` goes to ``on_log`` and the
    result's ``history``. Stops with
    :class:`NonFiniteLossError` naming the step and term on NaN/inf.
    """
    params = [p for p in objective.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(params, lr=config.lr, weight_decay=config.weight_decay)
    scheduler = warmup_cosine(optimizer, config.steps, config.warmup_steps, config.min_lr_ratio)
    net = objective.velocity_net
    result = TrainResult(EMA(net, config.ema_decay) if config.ema_decay is not None else None)
    objective.train()
    bar = tqdm(range(config.steps), disable=not config.progress, desc="train")
    tic = time.perf_counter()
    for step in bar:
        losses = objective(next_batch())
        _check_finite(losses, step)
        optimizer.zero_grad(set_to_none=True)
        total_loss(losses).backward()
        if config.grad_clip is not None:
            torch.nn.utils.clip_grad_norm_(params, config.grad_clip)
        optimizer.step()
        scheduler.step()
        if result.ema is not None and (step + 1) % config.ema_every == 0:
            result.ema.update(net)
        if (step + 1) % config.log_every == 0 or step + 1 == config.steps:
            elapsed = time.perf_counter() - tic
            row = {"step": step + 1, "lr": scheduler.get_last_lr()[0], "steps_per_s": (step + 1) / elapsed}
            row.update({k: float(v.detach()) for k, v in losses.items() if v.numel() == 1})
            result.history.append(row)
            bar.set_postfix(loss=f"{float(total_loss(losses).detach()):.4f}")
            if on_log is not None:
                on_log(row)
    return result
