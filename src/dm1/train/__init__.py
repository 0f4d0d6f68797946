"""Training: AdamW with warmup + cosine, gradient clipping, EMA, checkpoints with exact resume, NaN guard,
CSV and TensorBoard logs."""

from dm1.train.checkpoint import (
    CHECKPOINT_FORMAT,
    CheckpointError,
    CheckpointWriteError,
    load_checkpoint,
    save_checkpoint,
)
from dm1.train.ema import EMA
from dm1.train.inference_checkpoint import TrainedPolicy, load_trained_policy, save_policy_checkpoint
from dm1.train.logs import CSVLog, TensorBoardLog
from dm1.train.schedule import warmup_cosine
from dm1.train.trainer import NonFiniteLossError, TrainConfig, Trainer, TrainResult, total_loss, train

__all__ = [
    "CHECKPOINT_FORMAT",
    "EMA",
    "CSVLog",
    "CheckpointError",
    "CheckpointWriteError",
    "NonFiniteLossError",
    "TensorBoardLog",
    "TrainConfig",
    "TrainResult",
    "TrainedPolicy",
    "Trainer",
    "load_checkpoint",
    "load_trained_policy",
    "save_checkpoint",
    "save_policy_checkpoint",
    "total_loss",
    "train",
    "warmup_cosine",
]
