"""Benchmarks pin torch to one intra-op thread (2 threads on 2 cores oversubscribe small nets)."""

import os
import platform

import pytest
import torch

THREADS = int(os.environ.get("DM1_BENCH_THREADS", "1"))
torch.set_num_threads(THREADS)


def pytest_report_header(config):
    return (
        f"dm1 benchmarks: torch {torch.__version__}, torch.get_num_threads()={torch.get_num_threads()}, "
        f"cpu={platform.processor() or platform.machine()}, cores={os.cpu_count()}"
    )


@pytest.fixture
def threads():
    return torch.get_num_threads()
