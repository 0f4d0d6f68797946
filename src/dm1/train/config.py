"""What a training run computes (:class:`TrainConfig`, the recipe's ``training`` part and what a
:class:`~dm1.train.Trainer` takes) and what it writes and shows (:class:`LogConfig`)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from dm1.utils.checks import check_at_least, check_range
from dm1.utils.dataclass_flags import flag_field

__all__ = ["PRECISIONS", "LogConfig", "TrainConfig"]

#: ``TrainConfig.precision`` -> the autocast dtype of the objective's forward pass (``dm1.train.trainer``)
PRECISIONS = {"fp32": torch.float32, "bf16": torch.bfloat16}


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation: AdamW with a linear warm-up and a cosine to ``min_lr_ratio * lr`` at the last
    step, optional gradient clipping, an EMA of the weights, the training seed and kept checkpoints.

    ``adam_beta1`` is AdamW's first beta (the second stays 0.999); ``ema_power`` switches the EMA's
    warm-up to Diffusion Policy's power law (:class:`~dm1.train.ema.EMA`).

    The defaults are the low-dim learner of the Square study (``docs/results.md``): lr 1e-3, 500 warm-up
    steps, cosine to 0. DM1's own were ``lr=1e-4, weight_decay=1e-6, warmup_steps=100,
    min_lr_ratio=0.1, grad_clip=1.0, ema_decay=0.995``.

    ``batch_size`` and ``seed`` are read by whoever builds the batches and the initial weights (the
    recipe runner: its replay buffer and :func:`torch.manual_seed`); the :class:`~dm1.train.Trainer` takes
    the batches ready made. ``precision="bf16"`` runs the objective's forward pass (and with it the
    MeanFlow target's JVP) under ``torch.autocast(dtype=torch.bfloat16)``; weights, optimizer state,
    EMA and the squared errors stay float32.
    """

    train_steps: int = flag_field(30_000, "gradient steps")
    batch_size: int = flag_field(256, "(observation, chunk) pairs per step")
    lr: float = flag_field(1e-3, "AdamW learning rate")
    adam_beta1: float = flag_field(0.9, "AdamW's first-moment decay (Diffusion Policy: 0.95)")
    weight_decay: float = flag_field(0.01, "AdamW weight decay")
    warmup_steps: int = flag_field(500, "linear learning-rate warm-up steps")
    min_lr_ratio: float = flag_field(0.0, "cosine floor relative to lr (1: constant after warm-up)")
    grad_clip: float | None = flag_field(None, "max global gradient norm (none: off)")
    ema_decay: float | None = flag_field(
        0.999, "decay of the weights' EMA, the evaluated policy (none: no EMA)"
    )
    ema_power: float | None = flag_field(
        None, "EMA warm-up d_n = min(ema_decay, 1 - (n-1)^-power) (Diffusion Policy: 0.75; none: dm1's)"
    )
    ema_every: int = flag_field(1, "steps between EMA updates")
    seed: int = flag_field(0, "training seed (weights, batches, noise)")
    keep_every: int | None = flag_field(
        None, "keep a checkpoint every N steps in <out>/snapshots/ (none: the latest only)"
    )
    precision: str = flag_field(
        "fp32", "forward-pass precision (bf16: autocast, for GPUs)", choices=tuple(PRECISIONS)
    )

    def __post_init__(self) -> None:
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {list(PRECISIONS)}, got {self.precision!r}")
        check_at_least(self, ("train_steps", "batch_size", "ema_every", "keep_every"))
        check_at_least(self, ("seed", "warmup_steps"), 0)
        check_range("lr", self.lr, low=0, low_inclusive=False)
        check_range("adam_beta1", self.adam_beta1, low=0, high=1, high_inclusive=False)
        check_range("ema_power", self.ema_power, low=0, low_inclusive=False, none_ok=True)
        check_range("ema_decay", self.ema_decay, low=0, high=1, high_inclusive=False, none_ok=True)


@dataclass(frozen=True)
class LogConfig:
    """What a run writes and shows, which does not change what it computes: a log row (CSV, and
    TensorBoard scalars under ``<out_dir>/tensorboard``) every ``log_every`` steps, a checkpoint every
    ``checkpoint_every`` steps and whenever ``checkpoint_minutes`` of wall-clock time have passed since the
    last one (with an ``out_dir``; and at the last step; ``None``: by steps only), so a killed run loses
    at most that much, a progress bar (``progress``). ``tensorboard``: ``None`` when the ``tensorboard``
    package is installed, ``True`` always (``ImportError`` without it), ``False`` never."""

    log_every: int = 50
    checkpoint_every: int = 1000
    checkpoint_minutes: float | None = 5.0
    progress: bool = False
    tensorboard: bool | None = None

    def __post_init__(self) -> None:
        check_at_least(self, ("log_every", "checkpoint_every"))
        check_range("checkpoint_minutes", self.checkpoint_minutes, low=0, finite=True, none_ok=True)
