"""dm1's robosuite tasks as torchrl environments (see ``docs/envs.md``).

- :func:`make_env`: the env pipeline, keys and shapes (module :mod:`dm1.envs.factory`).
- :func:`execute_chunks`: a chunk policy executing ``act_steps`` actions per plan
  (module :mod:`dm1.envs.chunking`).
"""

from dm1.envs.chunking import ChunkExecution, execute_chunks, probe_chunk_len
from dm1.envs.factory import env_seeds, make_env
from dm1.envs.normalization import MinMaxTransform
from dm1.envs.robosuite_gym import CONTROL_FREQ, RobosuiteGymEnv, image_key
from dm1.envs.robosuite_import import OBS_MODES

__all__ = [
    "CONTROL_FREQ",
    "OBS_MODES",
    "ChunkExecution",
    "MinMaxTransform",
    "RobosuiteGymEnv",
    "env_seeds",
    "execute_chunks",
    "image_key",
    "make_env",
    "probe_chunk_len",
]
