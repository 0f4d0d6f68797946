"""Read dm1 episode logs (or any MCAP file with protobuf and JSON channels) back into Python.

Protobuf messages (``foxglove.CompressedImage``, ``foxglove.FrameTransform``, ...) decode with
``mcap-protobuf-support`` to protobuf objects (``msg.translation.x``, ``msg.data``); JSON messages decode
to plain ``dict`` / ``list`` values.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from typing import Any

from mcap.decoder import DecoderFactory
from mcap.reader import make_reader
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory

__all__ = ["JsonDecoderFactory", "read_mcap", "read_mcap_metadata"]


class JsonDecoderFactory(DecoderFactory):
    """``mcap`` decoder factory for ``json``-encoded channels: message bytes -> :func:`json.loads`."""

    def decoder_for(self, message_encoding: str, schema: Schema | None) -> Callable[[bytes], Any] | None:
        if message_encoding != "json":
            return None
        return json.loads


def read_mcap(path: str | os.PathLike[str]) -> dict[str, list[tuple[int, Any]]]:
    """All messages of an MCAP file, ``{topic: [(log_time_ns, decoded message), ...]}`` in log-time order.

    Topics whose channel holds no message are absent.
    """
    messages: dict[str, list[tuple[int, Any]]] = {}
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[ProtobufDecoderFactory(), JsonDecoderFactory()])
        for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            messages.setdefault(channel.topic, []).append((message.log_time, decoded))
    return messages


def read_mcap_metadata(path: str | os.PathLike[str]) -> dict[str, dict[str, str]]:
    """The MCAP metadata records of a file, ``{record name: {key: value}}`` (e.g. ``dm1.status``)."""
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        return {record.name: dict(record.metadata) for record in reader.iter_metadata()}
