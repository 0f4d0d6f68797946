"""Training: AdamW with warmup + cosine, gradient clipping, EMA, checkpoints with exact resume, NaN guard,
CSV and TensorBoard logs."""

from dm1.train.checkpoint import (
    CHECKPOINT_FORMAT,
    CheckpointError,
    CheckpointWriteError,
    load_checkpoint,
    save_checkpoint,
)
from dm1.train.config import LogConfig, TrainConfig
from dm1.train.ema import EMA
from dm1.train.inference_checkpoint import LoadedPolicy, load_policy, save_policy_checkpoint
from dm1.train.logs import CSVLog, TensorBoardLog
from dm1.train.schedule import warmup_cosine
from dm1.train.trainer import NonFiniteLossError, Trainer, TrainResult, total_loss, train

__all__ = [
    "CHECKPOINT_FORMAT",
    "EMA",
    "CSVLog",
    "CheckpointError",
    "CheckpointWriteError",
    "LoadedPolicy",
    "LogConfig",
    "NonFiniteLossError",
    "TensorBoardLog",
    "TrainConfig",
    "TrainResult",
    "Trainer",
    "load_checkpoint",
    "load_policy",
    "save_checkpoint",
    "save_policy_checkpoint",
    "total_loss",
    "train",
    "warmup_cosine",
]
