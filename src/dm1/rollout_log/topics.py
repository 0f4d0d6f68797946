"""Topic names, frame ids and JSON schemas of dm1 episode logs (``.mcap`` files for Foxglove).

Every logged control step ``i`` is stamped ``start_time_ns + round(i * 1e9 / control_freq)``; the log
time, the publish time and the message's own ``timestamp`` field (protobuf messages) all agree.

- ``/camera/<camera>``: ``foxglove.CompressedImage`` (protobuf), one camera frame, ``format`` ``png`` or
  ``jpeg``, ``frame_id`` = the camera name.
- ``/tf/<frame>``: ``foxglove.FrameTransform`` (protobuf), pose of ``<frame>`` (``child_frame_id``) in
  ``world`` (``parent_frame_id``); translation in metres, rotation a unit quaternion ``(x, y, z, w)``.
- ``/policy/plan``: ``dm1.PolicyPlan`` (json) ``{"step": i, "chunk": [[...]], "nfe": K}``, the planned
  action chunk of shape ``(H, A)`` and the network function evaluations spent on it (``null`` if unknown).
- ``/action``: ``dm1.Action`` (json) ``{"step": i, "action": [...]}``, the executed action, shape ``(A,)``.
- ``/reward``: ``dm1.Reward`` (json) ``{"step": i, "value": r}``.
- ``/success``: ``dm1.Success`` (json) ``{"step": i, "value": true}``.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "ACTION_TOPIC",
    "JSON_SCHEMAS",
    "PLAN_TOPIC",
    "REWARD_TOPIC",
    "SUCCESS_TOPIC",
    "WORLD_FRAME",
    "camera_topic",
    "transform_topic",
]

WORLD_FRAME = "world"
PLAN_TOPIC = "/policy/plan"
ACTION_TOPIC = "/action"
REWARD_TOPIC = "/reward"
SUCCESS_TOPIC = "/success"

_STEP = {"type": "integer", "minimum": 0, "description": "control step index i (time = i / control_freq)"}

JSON_SCHEMAS: dict[str, dict[str, Any]] = {
    PLAN_TOPIC: {
        "title": "dm1.PolicyPlan",
        "type": "object",
        "properties": {
            "step": _STEP,
            "chunk": {
                "type": "array",
                "description": "planned action chunk, shape (H, A), in the env's action space",
                "items": {"type": "array", "items": {"type": "number"}},
            },
            "nfe": {
                "type": ["integer", "null"],
                "minimum": 0,
                "description": "network function evaluations spent on this plan",
            },
        },
        "required": ["step", "chunk", "nfe"],
    },
    ACTION_TOPIC: {
        "title": "dm1.Action",
        "type": "object",
        "properties": {
            "step": _STEP,
            "action": {
                "type": "array",
                "items": {"type": "number"},
                "description": "action executed at this step, shape (A,)",
            },
        },
        "required": ["step", "action"],
    },
    REWARD_TOPIC: {
        "title": "dm1.Reward",
        "type": "object",
        "properties": {"step": _STEP, "value": {"type": "number", "description": "reward of this step"}},
        "required": ["step", "value"],
    },
    SUCCESS_TOPIC: {
        "title": "dm1.Success",
        "type": "object",
        "properties": {"step": _STEP, "value": {"type": "boolean", "description": "task success flag"}},
        "required": ["step", "value"],
    },
}


def camera_topic(camera: str) -> str:
    """Topic of a camera's frames, ``/camera/<camera>``."""
    return f"/camera/{camera}"


def transform_topic(frame: str) -> str:
    """Topic of a frame's pose in ``world``, ``/tf/<frame>``."""
    return f"/tf/{frame}"
