"""dm1 asks OpenMP for sleeping waits (a spinning 2-thread training collapses beside a busy process:
benchmarks/test_contention.py), unless the user chose a wait policy or a spin count."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

PROBE = "import dm1, os; print(os.environ.get('OMP_WAIT_POLICY'), os.environ.get('GOMP_SPINCOUNT'))"


@pytest.mark.parametrize(
    "given, seen",
    [
        ({}, "PASSIVE None"),
        ({"OMP_WAIT_POLICY": "ACTIVE"}, "ACTIVE None"),
        ({"GOMP_SPINCOUNT": "1000"}, "None 1000"),
    ],
)
def test_importing_dm1_chooses_sleeping_waits_unless_the_user_chose(given, seen):
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")} | given
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == seen
