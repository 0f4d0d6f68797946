import os

import pytest
import torch

# Small nets are 10-20x slower with two oversubscribed threads on a 2-core machine.
torch.set_num_threads(1)
os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)
