"""robomimic HDF5 demonstrations as a torchrl replay buffer of (observation history, action chunk, mask)
batches; see ``docs/data.md``.

- :class:`RobomimicDataset`: reads, validates and normalises a file; ``.replay_buffer(batch_size, seed)``.
- :class:`RobomimicFile`: the validated h5py reader underneath.
- :func:`chunk_indices`, :class:`GatherChunks`: the chunk index records and the gather transform.
- :class:`ObservationNoise`: Gaussian noise on a batch's normalised observations (training only).
- :class:`DatasetError`: raised for every bad file, naming the file and the key or demo at fault.
"""

from dm1.data.augment import ObservationNoise
from dm1.data.chunks import GatherChunks, chunk_indices
from dm1.data.dataset import RobomimicDataset, task_for_env
from dm1.data.errors import DatasetError
from dm1.data.robomimic_file import Demo, RobomimicFile, file_obs_key

__all__ = [
    "DatasetError",
    "Demo",
    "GatherChunks",
    "ObservationNoise",
    "RobomimicDataset",
    "RobomimicFile",
    "chunk_indices",
    "file_obs_key",
    "task_for_env",
]
