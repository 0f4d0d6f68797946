"""Write one evaluation (or expert) episode to an ``.mcap`` file that Foxglove opens as is.

:class:`EpisodeLogger` is a context manager; each :meth:`EpisodeLogger.log_step` writes one control
step on the topics listed in :mod:`dm1.rollout_log.topics`, all stamped
``start_time_ns + round(step * 1e9 / control_freq)`` (deterministic, never the wall clock). Messages are
Foxglove's protobuf schemas (``foxglove.CompressedImage``, ``foxglove.FrameTransform``, encoded by the
``foxglove`` SDK) and JSON with a JSON schema (:data:`~dm1.rollout_log.topics.JSON_SCHEMAS`), written by the
``mcap`` package's writer (zstd chunks of :data:`CHUNK_BYTES`).

File safety: messages go to ``<stem>.partial.mcap`` (:func:`partial_path`) and ``__exit__`` always
finishes that file (summary, index, footer) and renames it to ``<path>`` with :func:`os.replace`, so
``<path>`` is either absent or a complete MCAP file. An episode whose ``with`` block raised is **kept**:
the file holds every step logged before the error and its ``dm1.status`` metadata record says ``status:
aborted`` with the error text (the error still propagates). Only a killed process (no ``__exit__``) can
leave a ``<stem>.partial.mcap`` behind; ``<path>`` is never half-written. Each chunk reaches the file
whole, with its length, in one unbuffered write once it is full, so such a leftover is a valid MCAP
stream up to its last complete chunk: the ``mcap`` package reads it front to back
(``NonSeekingReader(f).iter_messages(log_time_order=False)`` yields every message of the complete
chunks, then raises ``EndOfFile``), so does :func:`dm1.rollout_log.read_mcap` (with a warning), and the
next logger of the same ``<path>`` overwrites it.

MCAP metadata records: ``dm1.episode`` (written on open: ``control_freq_hz``, ``start_time_ns``,
``cameras``, ``image_format``, ``world_frame``), ``dm1.user`` (the caller's ``metadata``, if any) and
``dm1.status`` (written on close: ``status`` = ``completed`` | ``aborted``, ``num_steps``, ``error``).
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from foxglove.messages import CompressedImage, FrameTransform, Quaternion, Timestamp, Vector3
from mcap.writer import CompressionType, Writer

import dm1
from dm1.rollout_log.image_encoding import IMAGE_FORMATS, encode_image, validate_image
from dm1.rollout_log.topics import (
    ACTION_TOPIC,
    JSON_SCHEMAS,
    PLAN_TOPIC,
    REWARD_TOPIC,
    SUCCESS_TOPIC,
    WORLD_FRAME,
    camera_topic,
    transform_topic,
)
from dm1.utils.checks import check_range

__all__ = ["CHUNK_BYTES", "EpisodeLogger", "Pose", "partial_path"]

Pose = tuple[Sequence[float], Sequence[float]]
"""``(position[3] in metres, quaternion[4] as (x, y, z, w))`` of a frame in ``world``."""

_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")
_QUAT_NORM_TOL = 1e-3
_NS_PER_S = 1_000_000_000
#: MCAP chunk size (uncompressed): what a killed writer can lose at most (a low-dim step is a few hundred bytes)
CHUNK_BYTES = 64 * 1024
_PARTIAL_SUFFIX = ".partial.mcap"


def partial_path(path: str | os.PathLike[str]) -> Path:
    """Where :class:`EpisodeLogger` writes ``path`` until the episode ends: ``<stem>.partial.mcap`` beside
    it (what a killed writer leaves; it opens in Foxglove and the ``mcap`` reader like any ``.mcap``)."""
    path = Path(path)
    stem = path.name[: -len(".mcap")] if path.name.endswith(".mcap") else path.name
    return path.with_name(stem + _PARTIAL_SUFFIX)


class _WriteThrough:
    """A file whose every ``write`` reaches the OS at once. The ``mcap`` writer writes each finished
    chunk (and each metadata record) with one ``write``, so a killed process loses only the open chunk;
    a raw unbuffered file would not do, since the writer wraps those in its own buffer."""

    def __init__(self, path: Path) -> None:
        self._file = path.open("wb")

    def write(self, data: bytes) -> int:
        written = self._file.write(data)
        self._file.flush()
        return written

    def tell(self) -> int:
        return self._file.tell()

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        self._file.close()


class EpisodeLogger:
    """Context manager that records one episode to ``path`` (an ``.mcap`` file).

    Args:
        path: destination file; its directory must exist.
        cameras: camera names allowed in ``log_step(images=...)``, one ``/camera/<name>`` topic each.
            Names use letters, digits, ``_`` and ``-``. Defaults to ``("agentview",)``.
        control_freq: control frequency in Hz; step ``i`` is stamped ``i / control_freq`` s after
            ``start_time_ns``. Defaults to ``20``.
        metadata: extra ``str -> str`` pairs stored as the ``dm1.user`` metadata record (e.g. task,
            checkpoint, seed). Defaults to none.

    Keyword Args:
        image_format: ``"png"`` (lossless) or ``"jpeg"``. Defaults to ``"png"``.
        start_time_ns: time of step 0 in nanoseconds. Defaults to ``0``.
        overwrite: replace an existing ``path`` instead of raising :class:`FileExistsError`.
            Defaults to ``False``.

    Examples:
        >>> import numpy as np, tempfile, os
        >>> path = os.path.join(tempfile.mkdtemp(), "episode.mcap")
        >>> with EpisodeLogger(path, cameras=("agentview",)) as log:
        ...     log.log_step(0, images={"agentview": np.zeros((8, 8, 3), np.uint8)},
        ...                  poses={"robot0_eef": ([0.1, 0.0, 1.0], [0.0, 0.0, 0.0, 1.0])},
        ...                  plan=np.zeros((4, 7)), nfe=1, action=np.zeros(7), reward=0.0, success=False)
        >>> os.path.exists(path)
        True
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        cameras: Sequence[str] = ("agentview",),
        control_freq: float = 20.0,
        metadata: Mapping[str, str] | None = None,
        *,
        image_format: str = "png",
        start_time_ns: int = 0,
        overwrite: bool = False,
    ) -> None:
        if isinstance(cameras, str):
            raise TypeError(f"cameras must be a sequence of names, got the string {cameras!r}")
        self.cameras = tuple(cameras)
        for camera in self.cameras:
            _check_name("camera", camera)
        if len(set(self.cameras)) != len(self.cameras):
            raise ValueError(f"camera names must be unique, got {self.cameras}")
        if not isinstance(control_freq, (int, float)):
            raise ValueError(f"control_freq must be a number of Hz, got {control_freq!r}")
        check_range("control_freq", control_freq, low=0, low_inclusive=False, finite=True, suffix="Hz")
        if image_format not in IMAGE_FORMATS:
            raise ValueError(f"image_format must be one of {IMAGE_FORMATS}, got {image_format!r}")
        check_range("start_time_ns", start_time_ns, low=0, integer=True)
        self.metadata = dict(metadata or {})
        for key, value in self.metadata.items():
            if not isinstance(key, str) or not isinstance(value, str):
                raise TypeError(f"metadata must map str to str, got {key!r}: {value!r}")
        self.path = Path(path)
        self.partial_path = partial_path(self.path)
        self.control_freq = float(control_freq)
        self.image_format = image_format
        self.start_time_ns = start_time_ns
        self.overwrite = overwrite
        self.num_steps = 0
        self._last_step: int | None = None
        self._writer: Writer | None = None
        self._stream: _WriteThrough | None = None
        self._entered = False
        self._channels: dict[str, int] = {}  # topic -> MCAP channel id
        self._sequence = 0

    def __enter__(self) -> EpisodeLogger:
        if self._entered:
            raise RuntimeError("EpisodeLogger can be entered only once")
        if self.path.exists() and not self.overwrite:
            raise FileExistsError(f"{self.path} exists; pass overwrite=True to replace it")
        self._entered = True
        # A stale partial file can only come from a killed earlier run; it is incomplete, so overwrite it.
        self._stream = _WriteThrough(self.partial_path)
        self._writer = Writer(self._stream, chunk_size=CHUNK_BYTES, compression=CompressionType.ZSTD)
        try:
            self._writer.start(profile="", library=f"dm1/{dm1.__version__}")
            self._open_channels()
        except BaseException:
            self._stream.close()
            self._writer = self._stream = None
            self.partial_path.unlink(missing_ok=True)
            raise
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        status = {"status": "completed" if exc is None else "aborted", "num_steps": str(self.num_steps)}
        if exc is not None:
            status["error"] = f"{type(exc).__name__}: {exc}"
        writer, stream, self._writer, self._stream = self._writer, self._stream, None, None
        try:
            writer.add_metadata("dm1.status", status)
            writer.finish()
            stream.close()
        except BaseException:
            stream.close()
            self.partial_path.unlink(missing_ok=True)
            raise
        os.replace(self.partial_path, self.path)

    def _channel(self, topic: str, schema_name: str, schema_encoding: str, schema: bytes, **kw: Any) -> int:
        """Register ``topic`` with its schema (once) and return its channel id."""
        if topic not in self._channels:
            schema_id = self._writer.register_schema(schema_name, schema_encoding, schema)
            message_encoding = "json" if schema_encoding == "jsonschema" else schema_encoding
            self._channels[topic] = self._writer.register_channel(topic, message_encoding, schema_id, **kw)
        return self._channels[topic]

    def _message(self, channel_id: int, log_time: int, data: bytes) -> None:
        self._sequence += 1
        self._writer.add_message(channel_id, log_time, data, log_time, sequence=self._sequence)

    def _open_channels(self) -> None:
        image = CompressedImage.get_schema()
        for camera in self.cameras:
            self._channel(camera_topic(camera), image.name, image.encoding, image.data)
        for topic, schema in JSON_SCHEMAS.items():
            self._channel(topic, schema["title"], "jsonschema", json.dumps(schema).encode())
        self._writer.add_metadata(
            "dm1.episode",
            {
                "control_freq_hz": repr(self.control_freq),
                "start_time_ns": str(self.start_time_ns),
                "cameras": ",".join(self.cameras),
                "image_format": self.image_format,
                "world_frame": WORLD_FRAME,
            },
        )
        self._writer.add_metadata("dm1.user", self.metadata)

    def time_ns(self, step: int) -> int:
        """Log time of control step ``step``: ``start_time_ns + round(step * 1e9 / control_freq)``."""
        return self.start_time_ns + round(step * _NS_PER_S / self.control_freq)

    def log_step(
        self,
        step: int,
        *,
        images: Mapping[str, np.ndarray] | None = None,
        poses: Mapping[str, Pose] | None = None,
        action: Any = None,
        plan: Any = None,
        reward: Any = None,
        success: Any = None,
        nfe: int | None = None,
    ) -> None:
        """Write control step ``step``; every argument left ``None`` is simply not logged this step.

        All inputs are checked before anything is written, so a rejected step leaves the file unchanged.

        Args:
            step: control step index, a non-negative int larger than the previous logged step.
            images: ``{camera: (H, W, 3) uint8 RGB}``, cameras among those given to the constructor.
            poses: ``{frame: (position[3], quaternion_xyzw[4])}`` in ``world``; ``frame`` names the
                child frame (letters, digits, ``_``, ``-``; not ``"world"``).
            action: executed action, shape ``(A,)``, finite.
            plan: planned action chunk, shape ``(H, A)``, finite.
            reward: scalar reward, finite.
            success: task success flag (bool).
            nfe: network function evaluations spent on ``plan`` (non-negative int); needs ``plan``.

        Raises:
            RuntimeError: called outside the ``with`` block.
            TypeError / ValueError: an input of the wrong type, shape or value; the message names it.
        """
        if self._writer is None:
            raise RuntimeError("log_step must be called inside `with EpisodeLogger(...) as log:`")
        step = _check_step(step, self._last_step)
        frames = self._check_images(images)
        transforms = {frame: _check_pose(frame, pose) for frame, pose in (poses or {}).items()}
        messages: dict[str, dict[str, Any]] = {}
        if nfe is not None and plan is None:
            raise ValueError("nfe was given without plan; nfe counts the evaluations spent on a plan")
        if plan is not None:
            messages[PLAN_TOPIC] = {
                "step": step,
                "chunk": _finite_array("plan", plan, ndim=2).tolist(),
                "nfe": None if nfe is None else _check_nfe(nfe),
            }
        if action is not None:
            messages[ACTION_TOPIC] = {
                "step": step,
                "action": _finite_array("action", action, ndim=1).tolist(),
            }
        if reward is not None:
            messages[REWARD_TOPIC] = {"step": step, "value": float(_finite_array("reward", reward, ndim=0))}
        if success is not None:
            messages[SUCCESS_TOPIC] = {"step": step, "value": _check_flag("success", success)}

        log_time = self.time_ns(step)
        stamp = Timestamp(log_time // _NS_PER_S, log_time % _NS_PER_S)
        for camera, image in frames.items():
            data = encode_image(image, self.image_format)
            message = CompressedImage(timestamp=stamp, frame_id=camera, data=data, format=self.image_format)
            self._message(self._channels[camera_topic(camera)], log_time, message.encode())
        for frame, (position, quaternion) in transforms.items():
            transform = FrameTransform(
                timestamp=stamp,
                parent_frame_id=WORLD_FRAME,
                child_frame_id=frame,
                translation=Vector3(x=position[0], y=position[1], z=position[2]),
                rotation=Quaternion(x=quaternion[0], y=quaternion[1], z=quaternion[2], w=quaternion[3]),
            )
            self._message(self._transform_channel(frame), log_time, transform.encode())
        for topic, message in messages.items():
            self._message(self._channels[topic], log_time, json.dumps(message).encode())
        self._last_step = step
        self.num_steps += 1

    def _check_images(self, images: Mapping[str, np.ndarray] | None) -> dict[str, np.ndarray]:
        checked = {}
        for camera, image in (images or {}).items():
            if camera not in self.cameras:
                raise ValueError(
                    f"unknown camera {camera!r}; this logger was opened with cameras {self.cameras}"
                )
            checked[camera] = validate_image(camera, image)
        return checked

    def _transform_channel(self, frame: str) -> int:
        schema = FrameTransform.get_schema()
        return self._channel(
            transform_topic(frame),
            schema.name,
            schema.encoding,
            schema.data,
            metadata={"parent_frame_id": WORLD_FRAME, "child_frame_id": frame},
        )


def _check_name(kind: str, name: object) -> None:
    if not isinstance(name, str) or not _NAME.match(name):
        raise ValueError(
            f"{kind} name must be a non-empty string of letters, digits, '_' or '-', got {name!r}"
        )


def _check_step(step: object, last_step: int | None) -> int:
    if isinstance(step, bool) or not isinstance(step, (int, np.integer)) or step < 0:
        raise ValueError(f"step must be a non-negative int, got {step!r}")
    if last_step is not None and step <= last_step:
        raise ValueError(f"step must increase from one call to the next: got {step} after {last_step}")
    return int(step)


def _check_nfe(nfe: object) -> int:
    if isinstance(nfe, bool) or not isinstance(nfe, (int, np.integer)) or nfe < 0:
        raise ValueError(f"nfe must be a non-negative int, got {nfe!r}")
    return int(nfe)


def _check_flag(name: str, value: object) -> bool:
    flag = np.asarray(value)
    if flag.dtype != np.bool_ or flag.ndim != 0:
        raise TypeError(f"{name} must be a bool, got {value!r}")
    return bool(flag)


def _finite_array(name: str, value: object, ndim: int) -> np.ndarray:
    """``value`` as a float64 array with ``ndim`` dims and only finite entries, or raise naming it."""
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise TypeError(f"{name} must be numeric, got {type(value).__name__}") from error
    if array.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimension(s), got shape {array.shape}")
    if not np.isfinite(array).all():
        raise ValueError(f"{name} contains non-finite values")
    return array


def _check_pose(frame: str, pose: Pose) -> tuple[list[float], list[float]]:
    _check_name("frame", frame)
    if frame == WORLD_FRAME:
        raise ValueError(f"frame {frame!r} is the parent frame of every pose and cannot be logged as a child")
    try:
        position, quaternion = pose
    except (TypeError, ValueError) as error:
        raise ValueError(f"pose of frame {frame!r} must be (position[3], quaternion_xyzw[4])") from error
    position = _finite_array(f"position of frame {frame!r}", position, ndim=1)
    quaternion = _finite_array(f"quaternion of frame {frame!r}", quaternion, ndim=1)
    if position.shape != (3,) or quaternion.shape != (4,):
        raise ValueError(
            f"pose of frame {frame!r} must be (position[3], quaternion_xyzw[4]), "
            f"got shapes {position.shape} and {quaternion.shape}"
        )
    norm = float(np.linalg.norm(quaternion))
    if abs(norm - 1.0) > _QUAT_NORM_TOL:
        raise ValueError(f"quaternion of frame {frame!r} must have unit norm, got norm {norm:.6f}")
    return position.tolist(), quaternion.tolist()
