"""How much memory a file may make dm1 allocate: every reader checks what a file declares (a dataset's
shape and dtype, a parquet file's uncompressed size, a video's frames, an MCAP record's or chunk's
length, a checkpoint's stored tensor bytes) against this budget before it reads, so a small file that
declares a huge or highly compressed payload is refused in one line instead of exhausting the machine.

The budget is half of the machine's physical memory, or what ``DM1_MEMORY_BUDGET`` says (bytes, or a
number with a ``K``/``M``/``G``/``T`` suffix, powers of 1024); the commands that read files set it with
``--memory-budget`` (:func:`set_memory_budget`, which also passes it to their worker processes).
"""

from __future__ import annotations

import os
import re

__all__ = [
    "ENV_VAR",
    "MemoryBudgetError",
    "check_declared_size",
    "machine_memory_bytes",
    "memory_budget",
    "parse_size",
    "set_memory_budget",
]

ENV_VAR = "DM1_MEMORY_BUDGET"
_SIZE = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*([KMGT]?)i?B?\s*$", re.IGNORECASE)
_UNITS = {"": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}


class MemoryBudgetError(Exception):
    """A file declares more data than the memory budget allows; nothing of it was read. Not a
    ``ValueError``: the readers' handlers of damaged bytes let it through unchanged."""


def parse_size(text: str) -> int:
    """``"8G"`` -> 8 * 2**30 bytes; ``"123"`` -> 123. :class:`ValueError` naming the text otherwise."""
    match = _SIZE.match(str(text))
    if not match or float(match.group(1)) <= 0:
        raise ValueError(
            f"a memory size is a positive number of bytes, optionally with K, M, G or T: got {text!r}"
        )
    return int(float(match.group(1)) * _UNITS[match.group(2).upper()])


def machine_memory_bytes() -> int:
    """This machine's physical memory in bytes."""
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def memory_budget() -> int:
    """The bytes one command may read from its files: ``DM1_MEMORY_BUDGET``, else half the machine's memory."""
    text = os.environ.get(ENV_VAR)
    if text:
        try:
            return parse_size(text)
        except ValueError as err:
            raise MemoryBudgetError(f"{ENV_VAR}: {err}") from None
    return machine_memory_bytes() // 2


def set_memory_budget(size: int | str | None) -> None:
    """Set this process's budget (and its future child processes'); ``None`` keeps the current one."""
    if size is not None:
        os.environ[ENV_VAR] = str(parse_size(size) if isinstance(size, str) else int(size))


def _human(nbytes: int) -> str:
    for unit in ("T", "G", "M", "K"):
        if nbytes >= _UNITS[unit]:
            return f"{nbytes / _UNITS[unit]:.1f} {unit}iB"
    return f"{nbytes} B"


def check_declared_size(declared: int, what: str) -> None:
    """:class:`MemoryBudgetError` when ``declared`` bytes (what a file says it holds, before any of it is
    read or inflated) exceed :func:`memory_budget`; ``what`` names the file and member."""
    budget = memory_budget()
    if declared > budget:
        raise MemoryBudgetError(
            f"{what} declares {_human(declared)}, over the memory budget of {_human(budget)} "
            f"(--memory-budget or {ENV_VAR} raises it); nothing was read"
        )
