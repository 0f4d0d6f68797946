"""robomimic HDF5 (dm1's scripted demonstrations, or robomimic's own) -> a LeRobotDataset v3.0 folder.

``python -m dm1.data.lerobot_export --hdf5 data/square_low_dim_200_noise0.1.hdf5 --out data/square_lerobot``
(``dm1-collect ... --format lerobot --out DIR`` collects and exports in one go). Needs ``pyarrow`` and,
with cameras, ``av`` (PyAV; ``pip install 'dm1[lerobot]'``); lerobot itself is not imported. The folder is
written beside ``--out`` under a temporary name and renamed into place when complete, so a failed export
leaves nothing behind. The layout: :mod:`dm1.data.lerobot_layout`.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from dm1.data.dataset import task_for_env
from dm1.data.errors import DatasetError
from dm1.data.lerobot_layout import (
    CODEBASE_VERSION,
    DATA_PATH,
    DM1_META,
    EPISODES_PATH,
    INDEX_FEATURES,
    TASKS_PATH,
    VIDEO_PATH,
    key_names,
    video_key_of,
)
from dm1.data.robomimic_file import Demo, RobomimicFile, file_obs_key
from dm1.tasks import TASKS

__all__ = ["export_lerobot", "main"]

#: what the robosuite tasks run at (``control_freq``) when the file does not say
DEFAULT_FPS = 20
#: LeRobot's own video settings (AV1, 4:2:0, a key frame every 2 frames, CRF 30)
VIDEO_CODEC, PIX_FMT, VIDEO_OPTIONS = "libsvtav1", "yuv420p", {"g": "2", "crf": "30"}


def export_lerobot(
    hdf5: str | os.PathLike,
    out: str | os.PathLike,
    *,
    cameras: Sequence[str] | None = None,
    task_text: str | None = None,
    overwrite: bool = False,
) -> Path:
    """Write the demos of ``hdf5`` as a LeRobotDataset v3.0 folder at ``out``; returns ``out``.

    Args:
        hdf5: a robomimic HDF5 file of a dm1 task (its ``env_args`` name the env).
        out: the folder to create; refused when it exists unless ``overwrite``.
        cameras: image keys to export as videos (``"agentview_image"``...; default: every image key of
            the file).
        task_text: the episodes' task description (default: ``"<task> (robosuite <env>)"``).

    Raises:
        DatasetError: the file is not a dm1 task's, or ``out`` exists.
    """
    hdf5, out = Path(hdf5), Path(out)
    if out.exists() and not overwrite:
        raise DatasetError(f"{out}: exists (overwrite=True, --overwrite, replaces it)")
    with RobomimicFile(hdf5) as file:
        task = task_for_env(file.env_name)
        if task is None:
            raise DatasetError(f"{hdf5}: env {file.env_name!r} is not a dm1 task; its keys are unknown")
        keys = [file_obs_key(k) for k in TASKS[task].low_dim_keys]
        images = list(cameras) if cameras is not None else file.available_obs_keys()[1]
        demos = file.read_demos(file.demo_names, keys, images)
        env_args = file.env_args
    fps = int((env_args.get("env_kwargs") or {}).get("control_freq", DEFAULT_FPS))
    text = task_text or f"{task} (robosuite {env_args['env_name']})"
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    try:
        _write(staging, demos, keys, images, fps, text, task, env_args)
        _move_into_place(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return out


def _groups(keys: Sequence[str]) -> dict[str, list[str]]:
    """``observation.state`` (the robot's keys) and ``observation.environment_state`` (the rest)."""
    robot = [k for k in keys if k.startswith("robot")]
    groups = {
        "observation.state": robot,
        "observation.environment_state": [k for k in keys if k not in robot],
    }
    return {name: members for name, members in groups.items() if members}


def _write(root, demos: list[Demo], keys, images, fps: int, text: str, task: str, env_args: dict) -> None:
    import pyarrow as pa

    groups = _groups(keys)
    lengths = np.array([len(d) for d in demos])
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    columns = {"action": np.concatenate([d.actions for d in demos]).astype(np.float32)}
    for name, members in groups.items():
        columns[name] = np.concatenate([np.concatenate([d.low_dim[k] for k in members], 1) for d in demos])
    frame_index = np.concatenate([np.arange(n) for n in lengths])
    table = {name: _fixed_list(values) for name, values in columns.items()}
    table |= {
        "timestamp": pa.array((frame_index / fps).astype(np.float32)),
        "frame_index": pa.array(frame_index.astype(np.int64)),
        "episode_index": pa.array(np.repeat(np.arange(len(demos)), lengths).astype(np.int64)),
        "index": pa.array(np.arange(lengths.sum(), dtype=np.int64)),
        "task_index": pa.array(np.zeros(lengths.sum(), dtype=np.int64)),
    }
    _parquet(root / DATA_PATH.format(chunk_index=0, file_index=0), pa.table(table))

    features = {
        "action": {
            "dtype": "float32",
            "shape": [columns["action"].shape[1]],
            "names": [f"action.{i}" for i in range(columns["action"].shape[1])],
        },
    }
    for name, members in groups.items():
        widths = [demos[0].low_dim[k].shape[1] for k in members]
        names = [n for k, w in zip(members, widths, strict=True) for n in key_names(k, w)]
        features[name] = {"dtype": "float32", "shape": [sum(widths)], "names": names}
    stats = {name: _stats(values) for name, values in columns.items()}
    for image_key in images:
        video_key = video_key_of(image_key)
        frames = np.concatenate([d.images[image_key] for d in demos])  # [N, H, W, 3] uint8
        _write_video(root / VIDEO_PATH.format(video_key=video_key, chunk_index=0, file_index=0), frames, fps)
        height, width = frames.shape[1:3]
        features[video_key] = {
            "dtype": "video",
            "shape": [height, width, 3],
            "names": ["height", "width", "channels"],
            "info": {
                "video.height": height,
                "video.width": width,
                "video.codec": "av1",
                "video.pix_fmt": PIX_FMT,
                "video.is_depth_map": False,
                "video.fps": fps,
                "video.channels": 3,
                "has_audio": False,
            },
        }
        stats[video_key] = _image_stats(frames)
    features |= INDEX_FEATURES

    episodes = {
        "episode_index": pa.array(np.arange(len(demos), dtype=np.int64)),
        "tasks": pa.array([[text]] * len(demos), type=pa.list_(pa.string())),
        "length": pa.array(lengths.astype(np.int64)),
        "data/chunk_index": pa.array(np.zeros(len(demos), np.int64)),
        "data/file_index": pa.array(np.zeros(len(demos), np.int64)),
        "dataset_from_index": pa.array(starts.astype(np.int64)),
        "dataset_to_index": pa.array((starts + lengths).astype(np.int64)),
        "meta/episodes/chunk_index": pa.array(np.zeros(len(demos), np.int64)),
        "meta/episodes/file_index": pa.array(np.zeros(len(demos), np.int64)),
    }
    for image_key in images:
        prefix = f"videos/{video_key_of(image_key)}/"
        episodes |= {
            prefix + "chunk_index": pa.array(np.zeros(len(demos), np.int64)),
            prefix + "file_index": pa.array(np.zeros(len(demos), np.int64)),
            prefix + "from_timestamp": pa.array(starts / fps),
            prefix + "to_timestamp": pa.array((starts + lengths) / fps),
        }
    _parquet(root / EPISODES_PATH.format(chunk_index=0, file_index=0), pa.table(episodes))
    _parquet(root / TASKS_PATH, _tasks_table([text]))

    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": _robot_type(env_args),
        "total_episodes": len(demos),
        "total_frames": int(lengths.sum()),
        "total_tasks": 1,
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": fps,
        "splits": {"train": f"0:{len(demos)}"},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH if images else None,
        "features": features,
    }
    _json(root / "meta/info.json", info)
    _json(root / "meta/stats.json", stats)
    _json(root / DM1_META, {"task": task, "env_args": env_args, "obs_keys": list(keys)})


def _robot_type(env_args: dict) -> str:
    """robosuite's ``robots`` (a name or a list of names) as one string: ``"Panda"``, ``"Panda+Panda"``."""
    robots = (env_args.get("env_kwargs") or {}).get("robots", "Panda")
    return "+".join(robots) if isinstance(robots, list) else str(robots)


def _fixed_list(values: np.ndarray):
    import pyarrow as pa

    flat = pa.array(values.astype(np.float32).reshape(-1))
    return pa.FixedSizeListArray.from_arrays(flat, values.shape[1])


def _tasks_table(texts: Sequence[str]):
    """``task_index`` with the task strings as the (pandas) index, as LeRobot's ``tasks.parquet`` is."""
    import pyarrow as pa

    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {
                "name": "task",
                "field_name": "task",
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": None,
            },
        ],
        "pandas_version": "2.2.0",
    }
    table = pa.table({"task_index": pa.array(range(len(texts)), pa.int64()), "task": pa.array(list(texts))})
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})


#: the quantiles LeRobot 0.4 keeps beside min, max, mean and std
QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}


def _stats(values: np.ndarray) -> dict:
    """min, max, mean, std, count (``[N]``) and :data:`QUANTILES` per column of ``[N, D]``."""
    values = values.astype(np.float64)
    stats = {
        "min": values.min(0).tolist(),
        "max": values.max(0).tolist(),
        "mean": values.mean(0).tolist(),
        "std": values.std(0).tolist(),
        "count": [int(values.shape[0])],
    }
    return stats | {name: np.quantile(values, q, axis=0).tolist() for name, q in QUANTILES.items()}


def _image_stats(frames: np.ndarray) -> dict:
    """Per channel over every pixel, in ``[0, 1]``, shaped ``[3, 1, 1]`` (LeRobot's image statistics)."""
    pixels = frames.reshape(-1, 3).astype(np.float64) / 255.0
    stats = _stats(pixels)
    return {k: (v if k == "count" else [[[x]] for x in v]) for k, v in stats.items()}


def _write_video(path: Path, frames: np.ndarray, fps: int) -> None:
    import av

    path.parent.mkdir(parents=True, exist_ok=True)
    av.logging.set_level(av.logging.ERROR)
    with av.open(str(path), "w") as container:
        stream = container.add_stream(VIDEO_CODEC, rate=fps)
        stream.height, stream.width = frames.shape[1:3]
        stream.pix_fmt, stream.options = PIX_FMT, dict(VIDEO_OPTIONS)
        for frame in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)


def _parquet(path: Path, table) -> None:
    import pyarrow.parquet as pq

    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path)


def _json(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2) + "\n")


def _move_into_place(staging: Path, out: Path) -> None:
    """``staging`` renamed to ``out``; an existing ``out`` is renamed aside first and removed after."""
    aside = None
    if out.exists():
        aside = out.with_name(f".{out.name}.replaced.tmp")
        shutil.rmtree(aside, ignore_errors=True)
        os.replace(out, aside)
    os.replace(staging, out)
    if aside is not None:
        shutil.rmtree(aside, ignore_errors=True)


def main(argv: Sequence[str] | None = None) -> None:
    from dm1.cli.errors import one_line_errors
    from dm1.utils.output_lock import lock_output

    p = argparse.ArgumentParser(
        prog="python -m dm1.data.lerobot_export", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--hdf5", required=True, help="a robomimic HDF5 file of a dm1 task")
    p.add_argument("--out", required=True, help="the LeRobotDataset folder to write")
    p.add_argument(
        "--cameras", nargs="*", default=None, help="image keys to export (default: all the file has)"
    )
    p.add_argument("--task-text", default=None, help="the episodes' task description")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    args = p.parse_args(argv)
    with one_line_errors("dm1.data.lerobot_export"), lock_output(args.out, "dataset"):
        out = export_lerobot(
            args.hdf5, args.out, cameras=args.cameras, task_text=args.task_text, overwrite=args.overwrite
        )
        print(f"wrote {out}")


if __name__ == "__main__":
    main()
