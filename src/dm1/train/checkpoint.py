"""Checkpoints: atomic writes, ``weights_only=True`` loads, clear errors for corrupt or foreign files."""

from __future__ import annotations

import os
import pickle
import zipfile
from pathlib import Path

import torch

from dm1.atomic import atomic_path

__all__ = ["CHECKPOINT_FORMAT", "CheckpointError", "load_checkpoint", "save_checkpoint"]

#: value of the ``format`` entry every dm1 checkpoint carries
CHECKPOINT_FORMAT = "dm1.checkpoint/1"


class CheckpointError(ValueError):
    """A checkpoint file is missing, unreadable, not a dm1 checkpoint, or does not fit the model."""


def save_checkpoint(state: dict, path: str | os.PathLike) -> Path:
    """Write ``state`` (plus ``format``) to ``path`` atomically: a temporary file in the same folder, then
    ``os.replace``. An interrupted write leaves the previous checkpoint intact and no partial file."""
    path = Path(path)
    with atomic_path(path) as tmp, tmp.open("wb") as handle:
        torch.save({"format": CHECKPOINT_FORMAT, **state}, handle)
        handle.flush()
        os.fsync(handle.fileno())
    return path


def load_checkpoint(path: str | os.PathLike, required: tuple[str, ...] = ()) -> dict:
    """Read a checkpoint with ``torch.load(weights_only=True)``; ``required`` entries must be present."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, EOFError, pickle.UnpicklingError, zipfile.BadZipFile, OSError) as err:
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(err).__name__}: {err})") from err
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        found = state.get("format") if isinstance(state, dict) else type(state).__name__
        raise CheckpointError(
            f"{path}: not a dm1 checkpoint (format {found!r}, expected {CHECKPOINT_FORMAT!r})"
        )
    missing = [key for key in required if key not in state]
    if missing:
        raise CheckpointError(f"{path}: checkpoint lacks {missing}")
    return state
