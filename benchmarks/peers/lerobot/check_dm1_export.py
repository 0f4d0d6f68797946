"""LeRobot's own ``LeRobotDataset`` opens a folder dm1 exported, frame for frame.

Run in this folder's environment (``./setup.sh``), not dm1's:

    HF_HUB_OFFLINE=1 .venv/bin/python check_dm1_export.py --root ../../../data/square_lerobot

For every frame ``i``, ``LeRobotDataset(...)[i]`` must give the parquet row's ``action``,
``observation.*``, ``episode_index``, ``frame_index``, ``timestamp`` and ``index`` exactly, and for each
camera a finite 3-channel frame, which LeRobot's own decoder finds at that episode's ``from_timestamp``
plus the frame's timestamp within its own tolerance (it raises otherwise); with ``--source-frames``,
the frame dm1 exported at that index (no frame of a neighbour). Prints one JSON line; exits 1 on the
first mismatch, naming the frame and key.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--root", required=True, help="the folder dm1 exported")
    p.add_argument("--every", type=int, default=1, help="check every N-th frame (videos are slow to seek)")
    p.add_argument(
        "--source-frames",
        help="an .npz of the exported cameras' source frames (key: the video key, uint8 [frames, H, W, 3] in "
        "index order): each decoded frame must be within 6 grey levels (mean) of its source and no closer to "
        "a neighbouring frame's source that differs visibly from its own",
    )
    p.add_argument(
        "--video-backend",
        default="pyav",
        help="LeRobot's decoder: pyav (torchcodec's wheel needs FFmpeg libraries this machine lacks)",
    )
    args = p.parse_args()
    root = Path(args.root).resolve()
    dataset = LeRobotDataset("dm1/export", root=root, video_backend=args.video_backend)
    rows = pq.read_table(sorted((root / "data").glob("chunk-*/file-*.parquet"))[0]).to_pylist()
    video_keys = list(dataset.meta.video_keys)
    sources = np.load(args.source_frames) if args.source_frames else {}
    checked, worst = 0, 0.0
    for i in range(0, len(rows), args.every):
        item, row = dataset[i], rows[i]
        for key, value in row.items():
            got = item[key].numpy() if isinstance(item[key], torch.Tensor) else np.asarray(item[key])
            if not np.array_equal(got.reshape(-1), np.asarray(value, dtype=got.dtype).reshape(-1)):
                print(
                    f"frame {i}: {key} is {got} in LeRobotDataset, {value} in the parquet row",
                    file=sys.stderr,
                )
                return 1
        for key in video_keys:
            frame = item[key]
            if frame.shape[0] != 3 or not torch.isfinite(frame).all():
                print(f"frame {i}: {key} decoded as {tuple(frame.shape)}", file=sys.stderr)
                return 1
            if key in sources:
                source = sources[key].astype(np.float32)
                decoded = frame.permute(1, 2, 0).numpy() * 255
                own = float(np.abs(decoded - source[i]).mean())
                worst = max(worst, own)
                # a neighbour closer than its own source, where the two sources differ visibly
                swapped = [
                    j
                    for j in (i - 1, i + 1)
                    if 0 <= j < len(source)
                    and np.abs(source[j] - source[i]).mean() > 4
                    and np.abs(decoded - source[j]).mean() < own
                ]
                if own > 6 or swapped:
                    print(
                        f"frame {i}: {key} is {own:.1f} grey levels from its source"
                        + (f", closer to frame {swapped[0]}'s" if swapped else ""),
                        file=sys.stderr,
                    )
                    return 1
        checked += 1
    print(
        json.dumps(
            {
                "root": str(root),
                "frames": len(rows),
                "checked": checked,
                "episodes": dataset.num_episodes,
                "video_keys": video_keys,
                "frames_compared_to_source": sorted(k for k in sources if k in video_keys),
                "worst_mean_abs_error": round(float(worst), 2),
                "fps": dataset.fps,
                "ok": True,
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
