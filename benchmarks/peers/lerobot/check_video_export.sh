#!/usr/bin/env bash
# LeRobot's LeRobotDataset decodes dm1's camera videos frame for frame: 3 scripted Lift demos rendered at
# 84 px from two cameras (dm1's environment), exported by dm1, read by LeRobot 0.4.4 (this folder's
# environment) and compared with the rendered frames. Usage: benchmarks/peers/lerobot/check_video_export.sh [DIR]
set -euo pipefail
cd "$(dirname "$0")/../../.."
DIR=${1:-$(mktemp -d)}
export MUJOCO_GL=egl OMP_NUM_THREADS=1 PYTHONPATH=src
.venv/bin/python -m dm1.experts --task lift --episodes 3 --obs image --cameras agentview robot0_eye_in_hand \
    --image-size 84 --workers 1 --out "$DIR/lift_image.hdf5"
.venv/bin/python -m dm1.data.lerobot_export --hdf5 "$DIR/lift_image.hdf5" --out "$DIR/lift_image_lerobot"
.venv/bin/python - "$DIR" <<'PY'
import sys
import h5py
import numpy as np
root = sys.argv[1]
with h5py.File(f"{root}/lift_image.hdf5") as f:
    demos = sorted(f["data"], key=lambda s: int(s.split("_")[1]))
    frames = {
        f"observation.images.{c}": np.concatenate([f[f"data/{d}/obs/{c}_image"][()] for d in demos])
        for c in ("agentview", "robot0_eye_in_hand")
    }
np.savez(f"{root}/source_frames.npz", **frames)
PY
HF_HUB_OFFLINE=1 benchmarks/peers/lerobot/.venv/bin/python benchmarks/peers/lerobot/check_dm1_export.py \
    --root "$DIR/lift_image_lerobot" --source-frames "$DIR/source_frames.npz"
