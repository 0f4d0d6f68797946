"""Chunk index tensors over concatenated demos, and the replay-buffer transform that gathers batches.

Steps of all demos are concatenated into one ``frames`` TensorDict of batch size ``[num_steps]``. Every step
``t`` of every demo starts one chunk, described by:

- ``obs_index`` int64 ``[obs_horizon]``: the steps ``t - obs_horizon + 1 ... t``, clamped to the demo's
  first step (history before the start repeats the first frame);
- ``action_index`` int64 ``[chunk_len]``: the steps ``t ... t + chunk_len - 1``, clamped to the demo's last step
  (the padding repeats the last action);
- ``action_mask`` bool ``[chunk_len]``: True where the step is inside the demo, False for padding;
- ``episode`` int64: the demo's position in the dataset.

Sampling a batch is then two gathers per key (:class:`GatherChunks`), with no per-sample Python loop.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor
from torchrl.envs.transforms import Transform

__all__ = ["GatherChunks", "chunk_indices"]


def chunk_indices(episode_lengths: Tensor, chunk_len: int, obs_horizon: int) -> TensorDict:
    """Index records of the chunk starting at every step.

    Args:
        episode_lengths: int64 ``[num_episodes]``, each >= 1; episodes are stored back to back.
        chunk_len: action chunk length (>= 1).
        obs_horizon: observation history length (>= 1).

    Returns:
        TensorDict of batch size ``[num_steps]`` with ``obs_index`` ``[num_steps, obs_horizon]``,
        ``action_index`` and ``action_mask`` ``[num_steps, chunk_len]`` and ``episode`` ``[num_steps]``.
    """
    episode_lengths = torch.as_tensor(episode_lengths, dtype=torch.int64)
    episode = torch.repeat_interleave(torch.arange(len(episode_lengths)), episode_lengths)
    first = (torch.cumsum(episode_lengths, 0) - episode_lengths)[episode, None]
    last = first + episode_lengths[episode, None] - 1
    step = torch.arange(len(episode))[:, None]
    history = step + torch.arange(1 - obs_horizon, 1)
    future = step + torch.arange(chunk_len)
    return TensorDict(
        {
            "obs_index": torch.maximum(history, first),
            "action_index": torch.minimum(future, last),
            "action_mask": future <= last,
            "episode": episode,
        },
        batch_size=[len(episode)],
    )


class GatherChunks(Transform):
    """Replay-buffer transform: index records (from :func:`chunk_indices`) -> training batch.

    Args:
        frames: TensorDict ``[num_steps]`` with ``observation`` float32 ``[num_steps, obs_dim]``, ``action``
            float32 ``[num_steps, action_dim]`` and any image keys uint8 ``[num_steps, 3, H, W]``.

    The output has the records' batch size ``[B]`` and holds ``observation`` ``[B, obs_horizon, obs_dim]``,
    each image key ``[B, obs_horizon, 3, H, W]``, ``action`` ``[B, chunk_len, action_dim]``, ``action_mask``
    ``[B, chunk_len]`` and ``episode`` ``[B]``, on the frames' device.
    """

    def __init__(self, frames: TensorDictBase) -> None:
        super().__init__()
        self.frames = frames

    def forward(self, records: TensorDictBase) -> TensorDict:
        device = self.frames.device
        obs_index = records["obs_index"].to(device)
        action_index = records["action_index"].to(device)
        batch = {key: self.frames[key][obs_index] for key in self.frames.keys() if key != "action"}
        batch["action"] = self.frames["action"][action_index]
        batch["action_mask"] = records["action_mask"].to(device)
        batch["episode"] = records["episode"].to(device)
        return TensorDict(batch, batch_size=records.batch_size, device=device)
