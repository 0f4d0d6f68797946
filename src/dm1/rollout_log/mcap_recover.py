"""Turn the ``<stem>.partial.mcap`` that a killed logger leaves behind into a complete, indexed MCAP file.

A killed :class:`~dm1.rollout_log.EpisodeLogger` leaves a file without summary, index or footer: Foxglove
and the ``mcap`` package's ``make_reader`` at its defaults cannot open it (the reader takes the truncated
tail for a record of absurd length). :func:`recover_mcap` reads it front to back (CRCs checked), keeps
every schema, channel, metadata record and message of its complete chunks (never one of the chunk the
kill cut off), and writes them, in order, to a new file that any MCAP reader opens, with a
``dm1.status`` record that says ``status: recovered``. The new file is written atomically; the partial
file is left as it is.

``python -m dm1.rollout_log recover runs/eval/x_mcap/ep0003.partial.mcap`` writes ``ep0003.mcap`` beside it.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import NamedTuple

import zstandard
from mcap.exceptions import EndOfFile, McapError
from mcap.records import Channel, Header, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from dm1.rollout_log.mcap_records import iter_records
from dm1.rollout_log.mcap_writer import CHUNK_BYTES
from dm1.rollout_log.topics import ACTION_TOPIC
from dm1.utils.atomic import atomic_path

__all__ = ["RecoveredLog", "recover_mcap", "recovered_path"]

_PARTIAL_SUFFIX = ".partial.mcap"


class RecoveredLog(NamedTuple):
    """What :func:`recover_mcap` wrote: the new file, its message count and its logged control steps."""

    path: Path
    messages: int
    steps: int


def recovered_path(partial: str | os.PathLike[str]) -> Path:
    """Where the recovered file of ``partial`` goes: ``<stem>.mcap`` for ``<stem>.partial.mcap`` (the
    path its logger was writing), else ``<stem>.recovered.mcap``."""
    partial = Path(partial)
    if partial.name.endswith(_PARTIAL_SUFFIX):
        return partial.with_name(partial.name[: -len(_PARTIAL_SUFFIX)] + ".mcap")
    return partial.with_name(f"{partial.stem}.recovered.mcap")


def _records(stream, name: Path) -> tuple[list, str | None]:
    """The records of ``stream`` up to the first damaged or missing one, and what stopped the read."""
    records = []
    try:
        for record in iter_records(stream, name):
            records.append(record)
    except (McapError, EndOfFile, ValueError, zstandard.ZstdError) as err:
        return records, type(err).__name__
    return records, None


def recover_mcap(
    partial: str | os.PathLike[str], out: str | os.PathLike[str] | None = None, overwrite: bool = False
) -> RecoveredLog:
    """Write the readable part of ``partial`` as a complete MCAP file at ``out`` (default
    :func:`recovered_path`).

    Raises:
        FileExistsError: ``out`` exists and not ``overwrite``.
        ValueError: ``partial`` does not start as an MCAP file (nothing is written).
    """
    partial = Path(partial)
    out = recovered_path(partial) if out is None else Path(out)
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out}: exists (overwrite=True replaces it)")
    with open(partial, "rb") as stream:
        records, stopped = _records(stream, partial)
    header = next((r for r in records if isinstance(r, Header)), None)
    if header is None:
        raise ValueError(f"{partial}: not an MCAP file (no header record)")
    messages = steps = 0
    with atomic_path(out) as tmp, open(tmp, "wb") as handle:
        writer = Writer(handle, chunk_size=CHUNK_BYTES, compression=CompressionType.ZSTD)
        writer.start(profile=header.profile, library=header.library)
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        action_channels: set[int] = set()
        for record in records:
            if isinstance(record, Schema):
                schema_ids[record.id] = writer.register_schema(record.name, record.encoding, record.data)
            elif isinstance(record, Channel):
                channel_ids[record.id] = writer.register_channel(
                    record.topic,
                    record.message_encoding,
                    schema_ids.get(record.schema_id, 0),
                    record.metadata,
                )
                if record.topic == ACTION_TOPIC:
                    action_channels.add(record.id)
            elif isinstance(record, Message) and record.channel_id in channel_ids:
                writer.add_message(
                    channel_ids[record.channel_id],
                    record.log_time,
                    record.data,
                    record.publish_time,
                    record.sequence,
                )
                messages += 1
                steps += record.channel_id in action_channels
            elif isinstance(record, Metadata) and record.name != "dm1.status":
                writer.add_metadata(record.name, record.metadata)
        writer.add_metadata(
            "dm1.status",
            {
                "status": "recovered",
                "num_steps": str(steps),
                "error": f"recovered from {partial.name}, read up to {stopped or 'its end'} (its writer was killed)",
            },
        )
        writer.finish()
    return RecoveredLog(out, messages, steps)
