"""MCAP rollout logs that open in Foxglove: one ``.mcap`` file per evaluation or expert episode.

- :class:`EpisodeLogger` (:mod:`dm1.rollout_log.mcap_writer`): context manager writing camera frames, frame
  transforms, the planned chunk, the executed action, reward, success and NFE per control step.
- :func:`read_mcap` / :func:`read_mcap_metadata` (:mod:`dm1.rollout_log.mcap_reader`): read a file back.
- :func:`recover_mcap` (:mod:`dm1.rollout_log.mcap_recover`; ``python -m dm1.rollout_log recover``): a
  killed logger's ``<stem>.partial.mcap`` as a complete, indexed file.
- :func:`poses_from_robosuite_obs` / :func:`poses_from_mujoco_bodies`
  (:mod:`dm1.rollout_log.robosuite_poses`): world poses from a robosuite env, as ``log_step(poses=...)``
  takes them.
- :mod:`dm1.rollout_log.topics`: topic names, frame ids and JSON schemas.

Needs the ``log`` extra (``foxglove-sdk``, ``mcap``, ``mcap-protobuf-support``) and Pillow. See
``docs/foxglove.md`` for the file layout and how to view it.
"""

from dm1.rollout_log.episodes import EpisodeRecorder
from dm1.rollout_log.mcap_reader import JsonDecoderFactory, PartialMCAPWarning, read_mcap, read_mcap_metadata
from dm1.rollout_log.mcap_recover import RecoveredLog, recover_mcap
from dm1.rollout_log.mcap_writer import EpisodeLogger, Pose, partial_path
from dm1.rollout_log.robosuite_poses import poses_from_mujoco_bodies, poses_from_robosuite_obs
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

__all__ = [
    "ACTION_TOPIC",
    "JSON_SCHEMAS",
    "PLAN_TOPIC",
    "REWARD_TOPIC",
    "SUCCESS_TOPIC",
    "WORLD_FRAME",
    "EpisodeLogger",
    "EpisodeRecorder",
    "JsonDecoderFactory",
    "PartialMCAPWarning",
    "Pose",
    "RecoveredLog",
    "camera_topic",
    "partial_path",
    "poses_from_mujoco_bodies",
    "poses_from_robosuite_obs",
    "read_mcap",
    "read_mcap_metadata",
    "recover_mcap",
    "transform_topic",
]
