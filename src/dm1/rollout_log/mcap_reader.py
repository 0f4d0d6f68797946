"""Read dm1 episode logs (or any MCAP file with protobuf and JSON channels) back into Python.

Protobuf messages (``foxglove.CompressedImage``, ``foxglove.FrameTransform``, ...) decode with
``mcap-protobuf-support`` to protobuf objects (``msg.translation.x``, ``msg.data``); JSON messages decode
to plain ``dict`` / ``list`` values.
"""

from __future__ import annotations

import json
import os
import struct
import warnings
from collections.abc import Callable
from typing import Any

import zstandard
from google.protobuf.message import DecodeError
from mcap.decoder import DecoderFactory
from mcap.exceptions import DecoderNotFoundError, EndOfFile, McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory

from dm1.rollout_log.mcap_records import iter_records

__all__ = ["JsonDecoderFactory", "PartialMCAPWarning", "read_mcap", "read_mcap_metadata"]


#: what the ``mcap`` reader and its decoders raise on a file cut short or damaged: a record or chunk
#: that ends early or fails its CRC, a chunk that does not decompress, a message that does not decode
_DAMAGED = (McapError, EndOfFile, ValueError, struct.error, zstandard.ZstdError, DecodeError, RuntimeError)


class PartialMCAPWarning(UserWarning):
    """:func:`read_mcap` read a file that was cut short; the messages before the break are returned."""


class JsonDecoderFactory(DecoderFactory):
    """``mcap`` decoder factory for ``json``-encoded channels: message bytes -> :func:`json.loads`."""

    def decoder_for(self, message_encoding: str, schema: Schema | None) -> Callable[[bytes], Any] | None:
        if message_encoding != "json":
            return None
        return json.loads


def read_mcap(path: str | os.PathLike[str]) -> dict[str, list[tuple[int, Any]]]:
    """All messages of an MCAP file, ``{topic: [(log_time_ns, decoded message), ...]}`` in log-time order.

    Topics whose channel holds no message are absent. The file is read front to back
    (:func:`~dm1.rollout_log.mcap_records.iter_records`: chunk CRCs checked, every record and chunk
    bounded by the memory budget before it is read). A file cut short (a writer killed before closing
    it, e.g. a leftover ``<stem>.partial.mcap``) ends without footer, and a damaged one has a chunk that
    fails its CRC, does not decompress or does not decode: the messages before the break are returned,
    and a :class:`PartialMCAPWarning` says how many (never a message of a damaged chunk).

    Raises:
        MemoryBudgetError: the file declares more data than the memory budget.
    """
    decoders = [ProtobufDecoderFactory(), JsonDecoderFactory()]
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    decode_of: dict[int, Callable[[bytes], Any]] = {}
    messages: dict[str, list[tuple[int, Any]]] = {}
    with open(path, "rb") as stream:
        try:
            for record in iter_records(stream, path):
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    channel = channels[record.channel_id]
                    if record.channel_id not in decode_of:
                        decode_of[record.channel_id] = _decoder(
                            decoders, channel, schemas.get(channel.schema_id)
                        )
                    decoded = decode_of[record.channel_id](record.data)
                    messages.setdefault(channel.topic, []).append((record.log_time, decoded))
        except (*_DAMAGED, KeyError) as err:  # KeyError: a message of a channel never declared
            count = sum(len(m) for m in messages.values())
            warnings.warn(
                f"{path}: MCAP file cut short or damaged ({type(err).__name__}); read the {count} messages "
                "before the break",
                PartialMCAPWarning,
                stacklevel=2,
            )
    return {topic: sorted(items, key=lambda item: item[0]) for topic, items in messages.items()}


def _decoder(
    factories: list[DecoderFactory], channel: Channel, schema: Schema | None
) -> Callable[[bytes], Any]:
    for factory in factories:
        decoder = factory.decoder_for(channel.message_encoding, schema)
        if decoder is not None:
            return decoder
    raise DecoderNotFoundError(f"no decoder for {channel.message_encoding!r} (topic {channel.topic!r})")


def read_mcap_metadata(path: str | os.PathLike[str]) -> dict[str, dict[str, str]]:
    """The MCAP metadata records of a file, ``{record name: {key: value}}`` (e.g. ``dm1.status``)."""
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        return {record.name: dict(record.metadata) for record in reader.iter_metadata()}
