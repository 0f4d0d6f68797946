"""Test helper: rewrite a checkpoint with one entry changed, keeping its content hash valid, so that the
change reaches the loaders' semantic checks (and not only the hash check)."""

from __future__ import annotations

from dm1.train import load_checkpoint, save_checkpoint


def rewritten(path, out, change):
    """``path``'s state with ``change(state)`` applied in place, saved (with a valid content hash) to ``out``;
    returns ``out``."""
    state = load_checkpoint(path)
    state.pop("format")
    change(state)
    save_checkpoint(state, out)
    return out
