"""Content digests of nested tensor structures (checkpoints, training data): one SHA-256 that changes
when any tensor's bytes, dtype, shape or place in the structure changes, or any other leaf does."""

from __future__ import annotations

import hashlib

import torch

__all__ = ["tensor_digest"]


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
