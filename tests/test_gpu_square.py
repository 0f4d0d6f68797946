"""benchmarks/gpu_square.py runs end to end, tiny, on the CPU (the GPU run is the same code on --device cuda)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from robomimic_fixture import write_robomimic

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import gpu_square

SQUARE_OBS_DIMS = {"robot0_eef_pos": 3, "robot0_eef_quat": 4, "robot0_gripper_qpos": 2, "object": 14}


def test_gpu_square_script_trains_and_evaluates_tiny_on_cpu(tmp_path):
    data = tmp_path / "square.hdf5"
    write_robomimic(data, (30, 25), env_name="NutAssemblySquare", obs_dims=SQUARE_OBS_DIMS)
    out = tmp_path / "gpu_square.json"
    argv = ["--device", "cpu", "--data", str(data), "--epochs", "2", "--batch-size", "16", "--episodes", "2"]
    argv += [
        "--eval-workers",
        "2",
        "--max-episode-steps",
        "8",
        "--out",
        str(out),
        "--run-dir",
        str(tmp_path / "run"),
    ]
    payload = gpu_square.main(argv)
    assert json.loads(out.read_text()) == payload
    assert payload["device"] == "cpu" and payload["train_steps"] == 7  # ceil(2 * 55 / 16)
    assert payload["episodes"] == 2 and 0.0 <= payload["success_rate"] <= 1.0 and payload["eval_s"] > 0
    assert (tmp_path / "run" / "checkpoint.pt").exists()
