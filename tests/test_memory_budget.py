"""Bounded reads (dm1.utils.memory_budget): every reader checks what a file declares against the memory
budget before it reads or inflates anything, and refuses in one line naming the file and member."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pyarrow.parquet as pq
import pytest

from dm1.cli.errors import USER_ERROR
from dm1.data import DatasetError
from dm1.data.robomimic_file import RobomimicFile
from dm1.train import CheckpointError, load_checkpoint
from dm1.utils.memory_budget import (
    ENV_VAR,
    MemoryBudgetError,
    check_declared_size,
    machine_memory_bytes,
    memory_budget,
    parse_size,
)
from robomimic_fixture import write_robomimic

ROOT = Path(__file__).resolve().parents[1]
LEROBOT_WRITTEN = ROOT / "tests" / "fixtures" / "lerobot_written"


def test_sizes_parse_and_the_default_is_half_the_machine(monkeypatch):
    assert [parse_size(t) for t in ("123", "4K", "1.5M", "8G", "2GiB", "1t")] == [
        123,
        4096,
        3 * 2**19,
        8 * 2**30,
        2 * 2**30,
        2**40,
    ]
    for bad in ("", "-1", "0", "lots", "8X"):
        with pytest.raises(ValueError, match="a memory size is a positive number"):
            parse_size(bad)
    monkeypatch.delenv(ENV_VAR, raising=False)
    assert memory_budget() == machine_memory_bytes() // 2
    monkeypatch.setenv(ENV_VAR, "plenty")
    with pytest.raises(MemoryBudgetError, match=ENV_VAR):
        memory_budget()
    monkeypatch.setenv(ENV_VAR, "1K")
    check_declared_size(1024, "f")
    with pytest.raises(MemoryBudgetError, match=r"^f declares 2\.0 KiB, over the memory budget of 1\.0 KiB"):
        check_declared_size(2048, "f")


def test_a_compressed_hdf5_dataset_declaring_more_than_the_budget_is_refused_before_it_is_inflated(
    tmp_path, monkeypatch
):
    path = tmp_path / "bomb.hdf5"
    write_robomimic(path, lengths=(4,))
    with h5py.File(path, "a") as file:  # 80 MB of zeros declared, a few KB on disk
        del file["data/demo_0/obs/object"]
        file["data/demo_0/obs"].create_dataset("object", shape=(4, 2_500_000), dtype="f8", compression="gzip")
    assert path.stat().st_size < 1_000_000
    monkeypatch.setenv(ENV_VAR, "10M")
    with RobomimicFile(path) as demos, pytest.raises(MemoryBudgetError) as refused:
        demos.read_demo("demo_0", ["object"])
    message = str(refused.value)
    assert message.startswith(f"{path}: reading 'data/demo_0/obs/object' brings what the file declares")
    assert "over the memory budget of 10.0 MiB" in message
    monkeypatch.setenv(ENV_VAR, "1G")
    with RobomimicFile(path) as demos:
        assert demos.read_demo("demo_0", ["object"]).low_dim["object"].shape == (4, 2_500_000)


def test_a_lerobot_folder_is_counted_table_by_table_and_frame_by_frame(monkeypatch):
    from dm1.data.lerobot_folder import LeRobotFolder

    monkeypatch.setenv(ENV_VAR, "100")
    with pytest.raises(DatasetError, match=r"\.parquet brings what .* declares .* over the memory budget"):
        LeRobotFolder(LEROBOT_WRITTEN)
    tables = sorted(LEROBOT_WRITTEN.glob("**/*.parquet"))
    declared = sum(
        pq.ParquetFile(f).metadata.row_group(i).total_byte_size
        for f in tables
        for i in range(pq.ParquetFile(f).metadata.num_row_groups)
    )
    monkeypatch.setenv(ENV_VAR, str(declared + 1000))  # the tables fit, the decoded video does not
    with LeRobotFolder(LEROBOT_WRITTEN) as folder:
        with pytest.raises(DatasetError, match=r"\.mp4 brings what .* over the memory budget"):
            folder.read_demo(folder.demo_names[0], ["observation.state"], ["front_image"])


def test_a_checkpoint_declaring_more_than_the_budget_is_refused_before_torch_reads_it(monkeypatch):
    checkpoint = ROOT / "zoo" / "square_mf.pt"
    monkeypatch.setenv(ENV_VAR, "4K")
    with pytest.raises(CheckpointError, match=rf"^{checkpoint}: the checkpoint declares .* over the memory"):
        load_checkpoint(checkpoint)
    monkeypatch.setenv(ENV_VAR, "1G")
    assert "ema" in load_checkpoint(checkpoint)


def test_an_mcap_log_is_bounded_chunk_by_chunk(tmp_path, monkeypatch):
    from dm1.rollout_log import EpisodeLogger, read_mcap, recover_mcap

    path = tmp_path / "episode.mcap"
    with EpisodeLogger(path) as log:
        for step in range(2000):
            log.log_step(
                step, plan=np.zeros((16, 7)), action=np.full(7, step), reward=0.0, success=False, nfe=1
            )
    monkeypatch.setenv(ENV_VAR, "100K")  # the first 64 KiB chunk fits, the file does not
    with pytest.raises(MemoryBudgetError, match=rf"^{path}: its chunks up to offset \d+ declares"):
        read_mcap(path)
    with pytest.raises(MemoryBudgetError):
        recover_mcap(path, tmp_path / "copy.mcap")
    assert not (tmp_path / "copy.mcap").exists()
    monkeypatch.setenv(ENV_VAR, "1G")
    assert len(read_mcap(path)["/action"]) == 2000


def test_the_commands_take_the_budget_as_a_flag_and_refuse_in_one_line(monkeypatch, capsys, tmp_path):
    import dm1.eval.cli

    monkeypatch.setenv(ENV_VAR, "1T")  # restored after the test, whatever the flag sets
    checkpoint = str(ROOT / "zoo" / "square_mf.pt")
    with pytest.raises(SystemExit) as stop:
        dm1.eval.cli.main(
            ["--checkpoint", checkpoint, "--memory-budget", "4K", "--out", str(tmp_path / "r.json")]
        )
    err = capsys.readouterr().err.strip().splitlines()
    assert stop.value.code == USER_ERROR and len(err) == 1
    assert (
        err[0].startswith(f"dm1-eval: error: {checkpoint}: the checkpoint declares")
        and "--memory-budget" in err[0]
    )
    with pytest.raises(SystemExit) as stop:
        dm1.eval.cli.main(["--checkpoint", checkpoint, "--memory-budget", "lots"])
    assert stop.value.code == USER_ERROR and "--memory-budget: a memory size" in capsys.readouterr().err
