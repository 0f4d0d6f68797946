"""Checkpoints: atomic writes, ``weights_only=True`` loads, clear errors for corrupt or foreign files.

Every checkpoint carries ``tensor_sha256``, a SHA-256 over the bytes, dtypes, shapes and places of all its
tensors, checked on load: torch does not verify the archive's own checksums, so without it a flipped byte
in the tensor data loads as a silently different model. Files of format ``dm1.checkpoint/1`` (written
before the hash) load without that check.
"""

from __future__ import annotations

import math
import os
import zipfile
from pathlib import Path

import torch

from dm1.utils.atomic import UnwritableError, atomic_path
from dm1.utils.digest import tensor_digest
from dm1.utils.memory_budget import MemoryBudgetError, check_declared_size

__all__ = [
    "CHECKPOINT_FORMAT",
    "MAX_ABS_WEIGHT",
    "CheckpointError",
    "CheckpointWriteError",
    "check_optimizer_state",
    "check_weights",
    "load_checkpoint",
    "save_checkpoint",
]

#: value of the ``format`` entry every dm1 checkpoint carries
CHECKPOINT_FORMAT = "dm1.checkpoint/2"
#: earlier formats that still load (``dm1.checkpoint/1``: no content hash)
_READABLE_FORMATS = (CHECKPOINT_FORMAT, "dm1.checkpoint/1")


class CheckpointError(ValueError):
    """A checkpoint file is missing, unreadable, not a dm1 checkpoint, or does not fit the model."""


class CheckpointWriteError(UnwritableError):
    """A checkpoint could not be written (a full disk, a folder that went away); the previous file at the
    same path, if any, is unchanged."""


#: what ``torch.save``'s archive writer raises when the file system refuses its bytes (a full disk)
_TORCH_WRITE_FAILURES = ("unexpected pos", "file write failed")


def save_checkpoint(state: dict, path: str | os.PathLike) -> Path:
    """Write ``state`` (plus ``format``) to ``path`` atomically: a temporary file in the same folder, then
    ``os.replace``. An interrupted write leaves the previous checkpoint intact and no partial file; a
    write the file system refuses (a full disk) raises :class:`CheckpointWriteError` saying so."""
    path = Path(path)
    existed = path.exists()
    try:
        with atomic_path(path) as tmp, tmp.open("wb") as handle:
            torch.save({"format": CHECKPOINT_FORMAT, **state, "tensor_sha256": tensor_digest(state)}, handle)
            handle.flush()
            os.fsync(handle.fileno())
    except (OSError, RuntimeError) as err:
        if isinstance(err, RuntimeError) and not any(s in str(err) for s in _TORCH_WRITE_FAILURES):
            raise
        reason = err.strerror if isinstance(err, OSError) and err.strerror else str(err).splitlines()[0]
        kept = f"the last good checkpoint {path} is unchanged" if existed else "no checkpoint was written"
        raise CheckpointWriteError(
            f"{path}: the file system refused the checkpoint (a full disk? {reason}); {kept}"
        ) from None
    return path


_HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
_ZIP_MAGIC = b"PK\x03\x04"  # torch.save's archive


def _foreign_file(path: Path) -> str | None:
    """What ``path`` is when it is plainly not a torch archive (an HDF5 dataset, a text file), else ``None``."""
    with path.open("rb") as handle:
        head = handle.read(512)
    if head.startswith(_HDF5_MAGIC):
        return "an HDF5 file (a dataset, e.g. from python -m dm1.experts: give it as --data)"
    if head.startswith(_ZIP_MAGIC):
        return None
    if not head:
        return "an empty file"
    try:
        head.decode("utf-8")
    except UnicodeDecodeError:
        return None  # binary: let torch.load say what it is
    return "a text file"


def _check_stored_size(path: Path) -> None:
    """The archive's entries (tensor storages, the pickle), as its directory declares them uncompressed,
    against the memory budget, before ``torch.load`` allocates any of them."""
    try:
        with zipfile.ZipFile(path) as archive:
            declared = sum(info.file_size for info in archive.infolist())
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, NotImplementedError):
        return  # not a readable zip archive (ValueError: a damaged name, too): torch.load names what it is
    try:
        check_declared_size(declared, f"{path}: the checkpoint")
    except MemoryBudgetError as err:
        raise CheckpointError(str(err)) from None


def load_checkpoint(path: str | os.PathLike, required: tuple[str, ...] = ()) -> dict:
    """Read a checkpoint with ``torch.load(weights_only=True)``; ``required`` entries must be present."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    foreign = _foreign_file(path)
    if foreign is not None:
        raise CheckpointError(f"{path}: {foreign}, not a checkpoint")
    _check_stored_size(path)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:
        if "weights_only" in str(err):  # torch's advice (weights_only=False) is wrong for a refused file
            raise CheckpointError(
                f"{path}: refused by torch.load(weights_only=True): it holds objects that are not tensors or "
                "plain containers, which no dm1 checkpoint does (a foreign or tampered file; do not load "
                "it with weights_only=False)"
            ) from err
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(err).__name__}: {err})") from err
    if not isinstance(state, dict) or state.get("format") not in _READABLE_FORMATS:
        found = state.get("format") if isinstance(state, dict) else type(state).__name__
        raise CheckpointError(
            f"{path}: not a dm1 checkpoint (format {found!r}, expected {CHECKPOINT_FORMAT!r})"
        )
    if state["format"] == CHECKPOINT_FORMAT:
        stored = state.pop("tensor_sha256", None)
        content = {k: v for k, v in state.items() if k != "format"}
        if stored != tensor_digest(content):
            raise CheckpointError(
                f"{path}: the tensor data do not match the checkpoint's content hash (the file was changed "
                "or corrupted after it was written)"
            )
    missing = [key for key in required if key not in state]
    if missing:
        raise CheckpointError(f"{path}: checkpoint lacks {missing}")
    return state


#: the largest weight magnitude a loaded network may have; trained dm1 networks stay below 10, so a
#: finite but absurd weight (1e30: a damaged or hostile file) is refused before it trains or acts
MAX_ABS_WEIGHT = 1e6


def check_weights(
    weights: dict, path: str | os.PathLike, name: str, like: dict[str, torch.Tensor] | None = None
) -> None:
    """:class:`CheckpointError` naming the first tensor of ``weights`` that no trained network holds: a
    NaN or infinite entry, a magnitude over :data:`MAX_ABS_WEIGHT`, or (given ``like``, the receiving
    module's ``state_dict()``) another dtype than the module's, which ``load_state_dict`` would cast
    silently."""
    if not isinstance(weights, dict):
        raise CheckpointError(f"{path}: {name} weights are {type(weights).__name__}, not a state dict")
    for key, value in weights.items():
        if not isinstance(value, torch.Tensor):
            continue
        want = None if like is None else like.get(key)
        if want is not None and value.dtype != want.dtype:
            raise CheckpointError(
                f"{path}: {name} weight {key!r} is {value.dtype}, the network's is {want.dtype}"
            )
        if not value.is_floating_point() or not value.numel():
            continue
        largest = float(value.abs().max())  # NaN or inf when any entry is
        if not math.isfinite(largest):
            raise CheckpointError(f"{path}: {name} weight {key!r} has non-finite values (NaN or inf)")
        if largest > MAX_ABS_WEIGHT:
            raise CheckpointError(
                f"{path}: {name} weight {key!r} holds values up to {largest:.3g}, beyond any trained "
                f"network's (|w| <= {MAX_ABS_WEIGHT:g})"
            )


def check_optimizer_state(optimizer: dict, path: str | os.PathLike) -> None:
    """A NaN or infinite moment in the optimizer's state would make the first resumed step non-finite:
    :class:`CheckpointError` naming the parameter and the entry instead."""
    per_param = optimizer.get("state") if isinstance(optimizer, dict) else None
    if not isinstance(per_param, dict):
        return  # not an optimizer's state at all: load_state_dict names that
    for param, entries in per_param.items():
        for key, value in entries.items() if isinstance(entries, dict) else ():
            if (
                isinstance(value, torch.Tensor)
                and value.is_floating_point()
                and not torch.isfinite(value).all()
            ):
                raise CheckpointError(
                    f"{path}: optimizer state {key!r} of parameter {param} has non-finite values"
                )
