"""The records of an MCAP file, front to back, within the memory budget: the one way dm1 reads MCAP bytes
(:func:`~dm1.rollout_log.read_mcap` and :func:`~dm1.rollout_log.recover_mcap` both use it).

Every record is bounded before it is read: its length by :data:`RECORD_SIZE_LIMIT` (and the memory
budget), a chunk's declared uncompressed size, summed over the file, by
:func:`~dm1.utils.memory_budget.memory_budget` before it is inflated. Chunk CRCs are checked.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from typing import IO

from mcap.records import Chunk, McapRecord
from mcap.stream_reader import StreamReader, breakup_chunk

from dm1.utils.memory_budget import check_declared_size, memory_budget

__all__ = ["RECORD_SIZE_LIMIT", "iter_records"]

#: the longest record read (a dm1 chunk is ~64 KiB; a far longer length is damage, not data)
RECORD_SIZE_LIMIT = 256 * 2**20


def iter_records(stream: IO[bytes], name: str | os.PathLike[str]) -> Iterator[McapRecord]:
    """Every record of ``stream`` in file order, chunks broken up into their records.

    Raises:
        mcap.exceptions.McapError, ValueError (a CRC), zstandard.ZstdError...: at the first damaged or
            missing byte (``EndOfFile`` for a file cut short), after yielding every record before it.
        MemoryBudgetError: when the chunks read so far declare more uncompressed bytes than the budget.
    """
    limit = min(RECORD_SIZE_LIMIT, memory_budget())
    inflated = 0
    for record in StreamReader(stream, emit_chunks=True, validate_crcs=True, record_size_limit=limit).records:
        if isinstance(record, Chunk):
            inflated += record.uncompressed_size
            check_declared_size(inflated, f"{name}: its chunks up to offset {stream.tell()}")
            yield from breakup_chunk(record, validate_crc=True)
        else:
            yield record
