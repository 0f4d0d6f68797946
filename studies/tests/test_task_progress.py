"""``studies/task_progress.py``: the milestones of Transport and Square read from the observation, and
a curve over checkpoints that reuses finished points."""

from __future__ import annotations

import json

import task_progress
import torch


def test_task_progress_reads_the_transport_milestones_from_the_observation():
    """studies/task_progress.py: lid lifted and off, trash lifted, hammer out of the bin and over
    the gap, in-bin flags, read from the right places of the 59-value observation."""

    def milestones(obs, success):
        return task_progress.milestones("transport", obs, success)

    obs = torch.zeros(3, 59)
    obs[:, 18:21] = torch.tensor([0.2, -0.45, 0.83])  # hammer in the start bin
    obs[:, 25:28] = torch.tensor([-0.2, 0.45, 0.83])  # trash in the target bin
    obs[:, 32:35] = torch.tensor([0.2, -0.45, 0.96])  # lid on the start bin
    assert not any(milestones(obs, False).values())
    obs[1, 34] = 1.05  # lid lifted, then carried aside
    obs[2, 32:35] = torch.tensor([-0.2, -0.45, 0.83])
    obs[2, 18:21] = torch.tensor([0.0, 0.0, 1.05])  # hammer at the handover point
    obs[2, 46] = 1.0  # trash_in_trash_bin (object-state starts at 18, flag at 28)
    got = milestones(obs, True)
    assert got == {
        "lid_lifted": True,
        "lid_off": True,
        "trash_lifted": False,
        "trash_in_bin": True,
        "hammer_lifted": True,
        "hammer_over_gap": True,
        "hammer_in_bin": False,
        "success": True,
    }


def test_task_progress_reads_the_square_milestones_from_the_observation():
    """Square: a grasp that closed on nothing, the nut lifted, over the peg, down on it."""
    obs = torch.zeros(4, 23)
    obs[:, 7:9] = torch.tensor([0.04, -0.04])  # fingers open
    obs[:, 16:19] = torch.tensor([-0.11, 0.15, 0.83])  # the nut on the table
    assert not any(task_progress.milestones("square", obs, False).values())
    obs[1, 7:9] = torch.tensor([0.001, -0.001])  # closed, the nut still down: missed
    obs[2, 16:19] = torch.tensor([0.22, 0.11, 0.95])  # lifted, over the peg
    obs[3, 16:19] = torch.tensor([0.23, 0.10, 0.84])  # down on it
    assert task_progress.milestones("square", obs, True) == dict.fromkeys(
        task_progress.MILESTONES["square"], True
    )
    obs[1, 7:9] = torch.tensor([0.015, -0.015])  # closed on the handle's width: not a miss
    assert not task_progress.milestones("square", obs, True)["grasp_missed"]


def test_task_progress_curve_reuses_finished_points_and_tabulates(tmp_path, capsys):
    """Several checkpoints: a stored point made from the same checkpoint bytes with the same NFE, seed
    and episode count is read back (no evaluation); other settings or a rewritten checkpoint are not
    reused; the table lists every milestone in order."""
    names = task_progress.MILESTONES["transport"]
    obs = torch.zeros(2, 59)
    obs[:, 32:35] = torch.tensor([0.2, -0.45, 0.96])
    assert tuple(task_progress.milestones("transport", obs, False)) == names  # the table's columns
    checkpoints = [tmp_path / f"step_{k}.pt" for k in (10, 20)]
    for k, checkpoint in enumerate(checkpoints):
        checkpoint.write_bytes(bytes([k]) * 64)
        stored = {
            "checkpoint": str(checkpoint),
            "checkpoint_sha256": task_progress.file_sha256(checkpoint),
            "nfe": 1,
            "seed": 100,
            "counts": {name: k for name in names},
            "episodes": [{}] * 3,
        }
        (tmp_path / f"{checkpoint.stem}_progress_nfe1.json").write_text(json.dumps(stored))
    finished = task_progress.finished
    point, later = tmp_path / "step_20_progress_nfe1.json", str(checkpoints[1])
    assert finished(point, later, 3, 1, 100)["counts"]["success"] == 1
    assert finished(point, later, 10, 1, 100) is None  # another episode count
    assert finished(point, later, 3, 5, 100) is None  # another NFE
    assert finished(point, later, 3, 1, 7) is None  # another evaluation seed
    assert finished(tmp_path / "missing.json", later, 3, 1, 100) is None
    task_progress.main(["--checkpoint", *map(str, checkpoints), "--episodes", "3"])
    table = capsys.readouterr().out.splitlines()[-4:]
    assert table[0] == "| checkpoint | episodes | " + " | ".join(names) + " |"
    assert table[3] == f"| {checkpoints[1]} | 3 | " + " | ".join(["1"] * len(names)) + " |"
    checkpoints[1].write_bytes(b"trained further")  # e.g. a resumed run's checkpoint.pt
    assert finished(point, later, 3, 1, 100) is None
