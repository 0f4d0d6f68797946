"""Atomic writes: a killed writer's temporary file is removed by the next write, a live one's is not."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

from dm1.utils.atomic import atomic_path

WRITER = """
import sys, time
from dm1.utils.atomic import atomic_path
with atomic_path(sys.argv[1]) as tmp:
    tmp.write_text("half")
    print("writing", flush=True)
    time.sleep(60)
"""


def _writer_inside_the_block(target):
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(target)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "writing"
    return proc


def _temporaries(target):
    return sorted(target.parent.glob(f".{target.name}.*.tmp"))


def test_a_killed_writers_temporary_is_removed_by_the_next_write(tmp_path):
    target = tmp_path / "checkpoint.pt"
    killed = _writer_inside_the_block(target)
    os.kill(killed.pid, signal.SIGKILL)
    killed.wait()
    assert len(_temporaries(target)) == 1 and not target.exists()  # what kill -9 leaves
    alive = _writer_inside_the_block(target)
    live_tmp = [t for t in _temporaries(target) if f".{alive.pid}." in t.name]
    try:
        with atomic_path(target) as tmp:
            tmp.write_text("whole")
        assert target.read_text() == "whole"
        assert _temporaries(target) == live_tmp  # the dead writer's is gone, the live writer's kept
    finally:
        alive.kill()
        alive.wait()
    time.sleep(0.1)
    with atomic_path(target) as tmp:
        tmp.write_text("again")
    assert _temporaries(target) == []
