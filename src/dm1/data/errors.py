"""The error every dataset problem is reported with."""

from __future__ import annotations

__all__ = ["DatasetError"]


class DatasetError(ValueError):
    """A dataset file is missing, unreadable or malformed; the message names the file and the group,
    demo or key at fault."""
