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
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory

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

    Topics whose channel holds no message are absent. Chunk CRCs are checked. A file cut short (a writer
    killed before closing it, e.g. a leftover ``<stem>.partial.mcap``) has no summary section, and a
    damaged one has a chunk that fails its CRC, does not decompress or does not decode: it is then read
    front to back up to the break, and a :class:`PartialMCAPWarning` says how many messages were
    recovered (never a message of a damaged chunk).
    """
    decoders = [ProtobufDecoderFactory(), JsonDecoderFactory()]
    try:
        with open(path, "rb") as stream:
            reader = make_reader(stream, validate_crcs=True, decoder_factories=decoders)
            messages: dict[str, list[tuple[int, Any]]] = {}
            for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
                messages.setdefault(channel.topic, []).append((message.log_time, decoded))
        return messages
    except _DAMAGED:
        pass
    messages = {}
    with open(path, "rb") as stream:
        reader = NonSeekingReader(stream, validate_crcs=True, decoder_factories=decoders)
        try:
            for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
                messages.setdefault(channel.topic, []).append((message.log_time, decoded))
        except _DAMAGED as err:
            count = sum(len(m) for m in messages.values())
            warnings.warn(
                f"{path}: MCAP file cut short or damaged ({type(err).__name__}); read the {count} messages "
                "before the break",
                PartialMCAPWarning,
                stacklevel=2,
            )
    return {topic: sorted(items, key=lambda item: item[0]) for topic, items in messages.items()}


def read_mcap_metadata(path: str | os.PathLike[str]) -> dict[str, dict[str, str]]:
    """The MCAP metadata records of a file, ``{record name: {key: value}}`` (e.g. ``dm1.status``)."""
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        return {record.name: dict(record.metadata) for record in reader.iter_metadata()}
