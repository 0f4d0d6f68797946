import os

import pytest
import torch

# Small nets are 10-20x slower with two oversubscribed threads on a 2-core machine.
torch.set_num_threads(1)
os.environ.setdefault("MUJOCO_GL", "egl")


def pytest_addoption(parser):
    parser.addoption(
        "--fuzz-scale",
        type=int,
        default=None,
        help="multiply the mutant counts of the fuzz tests (default 1: the make test counts)",
    )


def pytest_configure(config):
    scale = config.getoption("--fuzz-scale")
    if scale is not None:
        if scale < 1:
            raise pytest.UsageError(f"--fuzz-scale must be >= 1, got {scale}")
        os.environ["DM1_FUZZ_SCALE"] = str(scale)


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)
