"""Content digests of nested tensor structures (checkpoints, training data): one SHA-256 that changes
when any tensor's bytes, dtype, shape or place in the structure changes, or any other leaf does."""

from __future__ import annotations

import hashlib
from collections.abc import Iterator

import torch

__all__ = ["nested_tensors", "tensor_digest"]


def nested_tensors(state: object, prefix: str = "") -> Iterator[tuple[str, torch.Tensor]]:
    """``(path, tensor)`` for every tensor of the nested ``state`` (dicts in key order as ``/key``, lists
    and tuples in order as ``/i``): what two checkpoints are compared by, tensor for tensor."""
    if isinstance(state, torch.Tensor):
        yield prefix, state
    elif isinstance(state, dict):
        for key in sorted(state, key=str):
            yield from nested_tensors(state[key], f"{prefix}/{key}")
    elif isinstance(state, (list, tuple)):
        for i, value in enumerate(state):
            yield from nested_tensors(value, f"{prefix}/{i}")


def tensor_digest(state: object) -> str:
    """SHA-256 of the nested ``state`` (dicts in key order, lists in order): each tensor's place in the
    structure, dtype, shape and bytes, and the ``repr`` of every other leaf (numbers, strings, None)."""
    digest = hashlib.sha256()

    def visit(node: object, where: str) -> None:
        if isinstance(node, torch.Tensor):
            data = node.detach().cpu().contiguous()
            digest.update(f"{where}|{data.dtype}|{tuple(data.shape)}|".encode())
            digest.update(data.reshape(-1).view(torch.uint8).numpy().tobytes())
        elif isinstance(node, dict):
            for key in sorted(node, key=str):
                visit(node[key], f"{where}/{key}")
        elif isinstance(node, (list, tuple)):
            for i, item in enumerate(node):
                visit(item, f"{where}[{i}]")
        else:  # numbers, strings, None: a flipped step count or name is caught too
            digest.update(f"{where}={node!r}|".encode())

    visit(state, "")
    return digest.hexdigest()
