"""Training: AdamW with warmup + cosine, gradient clipping, EMA, NaN guard."""

from dm1.train.ema import EMA
from dm1.train.loop import NonFiniteLossError, TrainConfig, TrainResult, total_loss, train
from dm1.train.schedule import warmup_cosine

__all__ = ["EMA", "NonFiniteLossError", "TrainConfig", "TrainResult", "total_loss", "train", "warmup_cosine"]
