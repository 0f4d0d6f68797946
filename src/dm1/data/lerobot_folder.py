"""A LeRobotDataset v3.0 folder read as demonstrations, with the interface of
:class:`~dm1.data.robomimic_file.RobomimicFile`, so that :class:`~dm1.data.RobomimicDataset` (its replay
buffer, observation history and action chunks) trains on it unchanged (``--data DIR``).

Episodes are the demos (``"episode_<i>"``). Low-dim keys: a float feature written by dm1 (per-dimension
names ``"<key>.<i>"``, :func:`~dm1.data.lerobot_layout.split_names`) splits back into dm1's keys
(``robot0_eef_pos``, ``object``...); any other float feature is one key under its own name
(``observation.state``). Video features ``observation.images.<camera>`` are the image keys
``<camera>_image``, decoded with PyAV. ``meta/dm1.json``, when present, gives the robosuite
``env_args`` (so the task is known); a foreign dataset has none, and its keys are named by the caller.

Everything is checked when the folder is opened or a key is read, and a fault is a
:class:`~dm1.data.DatasetError` naming the file and key: missing or malformed metadata (version, fps,
features, totals), parquet columns of another shape than ``info.json`` states, a ``total_frames`` or
``total_episodes`` that the files do not hold, episodes whose frame ranges are not contiguous, an
unknown feature name asked for, non-finite values, a video with fewer frames than its episodes need.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from dm1.data.errors import DatasetError
from dm1.data.lerobot_layout import DM1_META, EPISODES_PATH, image_key_of, split_names
from dm1.data.robomimic_file import Demo, check_same_shapes
from dm1.utils.memory_budget import MemoryBudgetError, check_declared_size

__all__ = ["LeRobotFolder", "is_lerobot_folder"]

_FLOATS = ("float32", "float64")


def is_lerobot_folder(path: str | Path) -> bool:
    """Whether ``path`` is a folder with ``meta/info.json`` (a LeRobotDataset)."""
    return (Path(path) / "meta" / "info.json").is_file()


class LeRobotFolder:
    """A LeRobotDataset v3.0 folder open for reading (the interface of ``RobomimicFile``).

    Attributes:
        path, env_args, env_name, demo_names, masks (``{}``), fps, features (``info.json``'s).

    ``allow_outside_links``: read files that are symbolic links leading out of the folder, or that
    ``info.json``'s ``video_path`` places outside it (refused by default, naming the file).
    """

    def __init__(self, path: str | Path, allow_outside_links: bool = False) -> None:
        self.path = Path(path)
        self.allow_outside_links = allow_outside_links
        self._declared_bytes = 0  # of the tables and frames read so far (the memory budget's count)
        info_path = self.path / "meta" / "info.json"
        if not info_path.is_file():
            raise DatasetError(f"{self.path}: not a LeRobotDataset folder (no meta/info.json)")
        if not allow_outside_links:
            self._refuse_links_out()
        info = self._json(info_path)
        self.info_path = info_path
        version = str(info.get("codebase_version", ""))
        if not version.startswith("v3"):
            raise DatasetError(f"{info_path}: codebase_version {version!r}; dm1 reads LeRobotDataset v3.x")
        self.fps = info.get("fps")
        if isinstance(self.fps, bool) or not isinstance(self.fps, (int, float)) or not self.fps > 0:
            raise DatasetError(f"{info_path}: 'fps' must be a number > 0, got {self.fps!r}")
        self.features = info.get("features")
        if not isinstance(self.features, dict) or "action" not in self.features:
            raise DatasetError(f"{info_path}: 'features' must be an object with an 'action' entry")
        for name, feature in self.features.items():
            shape = feature.get("shape") if isinstance(feature, dict) else None
            if not isinstance(shape, list) or not all(isinstance(n, int) and n >= 1 for n in shape):
                raise DatasetError(f"{info_path}: feature {name!r} has no valid 'shape' (got {shape!r})")
        self.data_path_template = info.get("data_path")
        self.video_path_template = info.get("video_path")
        self._frames = self._read_frames(info)
        self._episodes = self._read_episodes(info)
        self.demo_names = [f"episode_{i}" for i in self._episodes["episode_index"]]
        self.masks: dict[str, list[str]] = {}
        dm1 = self.path / DM1_META
        self.env_args = self._json(dm1).get("env_args") if dm1.is_file() else None
        self.env_name = self.env_args.get("env_name") if self.env_args else None
        self._keys = self._low_dim_layout()
        self._videos: dict[str, np.ndarray] = {}

    def __enter__(self) -> LeRobotFolder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._videos.clear()

    def _fail(self, message: str) -> DatasetError:
        return DatasetError(f"{self.path}: {message}")

    def _refuse_links_out(self) -> None:
        """:class:`DatasetError` naming the first file or folder under the dataset that is a symbolic
        link leading out of it."""
        root = self.path.resolve()
        for folder, names, files in os.walk(self.path):
            for name in [*names, *files]:
                entry = Path(folder) / name
                if entry.is_symlink() and not entry.resolve().is_relative_to(root):
                    raise DatasetError(
                        f"{entry}: a symbolic link out of the dataset folder (to {entry.resolve()}); dm1 "
                        "reads only the folder it is given (--allow-outside-links to read it anyway)"
                    )

    @staticmethod
    def _json(path: Path) -> dict:
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError) as err:
            raise DatasetError(f"{path}: not readable JSON ({err})") from None
        if not isinstance(data, dict):
            raise DatasetError(f"{path}: must hold a JSON object")
        return data

    def _take(self, nbytes: int, what: str) -> None:
        """Count ``nbytes`` more declared bytes against the memory budget (everything read stays in memory)."""
        self._declared_bytes += nbytes
        try:
            check_declared_size(self._declared_bytes, f"{what} brings what {self.path}")
        except MemoryBudgetError as err:
            raise DatasetError(str(err)) from None

    def _parquet(self, path: Path):
        import pyarrow.parquet as pq

        try:
            metadata = pq.ParquetFile(path).metadata  # the footer: sizes declared before any row is read
            self._take(
                sum(metadata.row_group(i).total_byte_size for i in range(metadata.num_row_groups)), str(path)
            )
            return pq.read_table(path)
        except DatasetError:
            raise
        except (OSError, ValueError) as err:
            raise DatasetError(f"{path}: not a readable parquet file ({err})") from None

    def _read_frames(self, info: dict) -> dict[str, np.ndarray]:
        """Every data file's columns, concatenated in file order and checked against ``info.json``."""
        files = sorted((self.path / "data").glob("chunk-*/file-*.parquet"))
        if not files:
            raise self._fail("no data/chunk-*/file-*.parquet files")
        tables = [self._parquet(f) for f in files]
        columns: dict[str, np.ndarray] = {}
        for name, feature in self.features.items():
            if feature.get("dtype") in ("video", "image", "string"):
                continue
            parts = []
            for file, table in zip(files, tables, strict=True):
                if name not in table.column_names:
                    raise DatasetError(f"{file}: no column {name!r} (info.json lists the feature)")
                parts.append(_column(table, name, file))
            values = np.concatenate(parts)
            width = int(np.prod(feature["shape"]))
            if values.reshape(len(values), -1).shape[1] != width:
                raise DatasetError(
                    f"{files[0]}: column {name!r} holds {values.reshape(len(values), -1).shape[1]} values per "
                    f"frame, but info.json states shape {feature['shape']}"
                )
            if values.dtype.kind == "f" and not np.isfinite(values).all():
                row = int(np.argwhere(~np.isfinite(values.reshape(len(values), -1)))[0][0])
                raise DatasetError(f"{files[0]}: column {name!r} has a non-finite value at frame {row}")
            columns[name] = values.reshape(len(values), width)
        for name in ("episode_index", "frame_index", "index"):
            if name not in columns:
                raise DatasetError(f"{self.info_path}: features lack {name!r}")
        total = info.get("total_frames")
        if total != len(columns["index"]):
            raise DatasetError(
                f"{self.info_path}: total_frames is {total!r}, but the data files hold {len(columns['index'])} frames"
            )
        return columns

    def _read_episodes(self, info: dict) -> dict[str, np.ndarray]:
        files = sorted((self.path / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
        if not files:
            raise self._fail(f"no {EPISODES_PATH.format(chunk_index=0, file_index=0)} (episodes metadata)")
        tables = [self._parquet(f) for f in files]
        needed = ["episode_index", "length", "dataset_from_index", "dataset_to_index"]
        for file, table in zip(files, tables, strict=True):
            missing = [c for c in needed if c not in table.column_names]
            if missing:
                raise DatasetError(f"{file}: episodes metadata lacks columns {missing}")
        episodes = {}
        for name in tables[0].column_names:
            if all(name in t.column_names for t in tables) and not name.startswith("stats/"):
                try:
                    episodes[name] = np.concatenate(
                        [t.column(name).to_numpy(zero_copy_only=False) for t in tables]
                    )
                except (TypeError, ValueError):
                    continue
        if info.get("total_episodes") != len(episodes["episode_index"]):
            raise DatasetError(
                f"{self.info_path}: total_episodes is {info.get('total_episodes')!r}, but {files[0].parent.parent} "
                f"lists {len(episodes['episode_index'])} episodes"
            )
        frame_episode = self._frames["episode_index"].reshape(-1)
        ranges = zip(
            episodes["episode_index"],
            episodes["dataset_from_index"],
            episodes["dataset_to_index"],
            episodes["length"],
            strict=True,
        )
        for episode, start, stop, length in ranges:
            if stop - start != length or start < 0 or stop > len(frame_episode):
                raise DatasetError(
                    f"{files[0]}: episode {episode}: frames [{start}, {stop}) do not fit its length {length} "
                    f"in the {len(frame_episode)} frames of the data files"
                )
            if length < 1 or not (frame_episode[start:stop] == episode).all():
                raise DatasetError(
                    f"{files[0]}: episode {episode}: data rows [{start}, {stop}) are not all episode {episode}"
                )
        return episodes

    def _low_dim_layout(self) -> dict[str, tuple[str, slice]]:
        """dm1 key -> (feature, columns of it)."""
        layout = {}
        for name, feature in self.features.items():
            if feature.get("dtype") not in _FLOATS or name in ("action", "timestamp"):
                continue
            parts = split_names(feature.get("names"))
            if parts is None or sum(w for _, w in parts) != int(np.prod(feature["shape"])):
                layout[name] = (name, slice(None))
                continue
            start = 0
            for key, width in parts:
                layout[key] = (name, slice(start, start + width))
                start += width
        return layout

    def _video_keys(self) -> dict[str, str]:
        """dm1 image key -> video feature."""
        return {image_key_of(n): n for n, f in self.features.items() if f.get("dtype") == "video"}

    def available_obs_keys(self, demo: str | None = None) -> tuple[list[str], list[str]]:
        """``(low_dim_keys, image_keys)``: dm1's names for the folder's features (module docstring)."""
        return list(self._keys), list(self._video_keys())

    def read_demos(
        self, names: Sequence[str], low_dim_keys: Sequence[str], image_keys: Sequence[str] = ()
    ) -> list[Demo]:
        demos = [self.read_demo(name, low_dim_keys, image_keys) for name in names]
        check_same_shapes(self.path, demos)
        return demos

    def read_demo(self, name: str, low_dim_keys: Sequence[str], image_keys: Sequence[str] = ()) -> Demo:
        """One episode as a :class:`~dm1.data.robomimic_file.Demo` (images ``[N, H, W, 3]`` uint8)."""
        index = self._episode_index(name)
        start, stop = (
            int(self._episodes["dataset_from_index"][index]),
            int(self._episodes["dataset_to_index"][index]),
        )
        self._check_keys(low_dim_keys, image_keys)
        low_dim = {}
        for key in low_dim_keys:
            feature, columns = self._keys[key]
            low_dim[key] = self._frames[feature][start:stop, columns].astype(np.float32)
        images = {key: self._episode_frames(key, index, start, stop) for key in image_keys}
        actions = self._frames["action"][start:stop].astype(np.float32)
        return Demo(name=name, actions=actions, low_dim=low_dim, images=images)

    def _episode_index(self, name: str) -> int:
        if name not in self.demo_names:
            raise self._fail(f"no episode {name!r} (episodes: {len(self.demo_names)})")
        return self.demo_names.index(name)

    def _check_keys(self, low_dim_keys: Sequence[str], image_keys: Sequence[str]) -> None:
        unknown = [k for k in low_dim_keys if k not in self._keys]
        unknown += [k for k in image_keys if k not in self._video_keys()]
        if unknown:
            low, images = self.available_obs_keys()
            raise DatasetError(
                f"{self.info_path}: no feature for key(s) {unknown}; low-dim keys: {low}, image keys: {images}"
            )

    def image_shapes(self, name: str, image_keys: Sequence[str]) -> dict[str, tuple[int, ...]]:
        """The frame shape ``(H, W, 3)`` of each image key of episode ``name``, from its video's stream
        header only (no frame is decoded), checked against info.json's feature shape."""
        index = self._episode_index(name)
        self._check_keys(low_dim_keys=(), image_keys=image_keys)
        shapes = {}
        for key in image_keys:
            video_key = self._video_keys()[key]
            path = self._video_path(video_key, index)
            with self._video(path) as container:
                context = container.streams.video[0].codec_context
                shapes[key] = (context.height, context.width, 3)
            self._check_frame_shape(path, video_key, shapes[key])
        return shapes

    def _video_path(self, video_key: str, index: int) -> Path:
        """The video file of feature ``video_key`` that holds episode ``index`` (inside the folder)."""
        prefix = f"videos/{video_key}/"
        missing = [
            c for c in ("chunk_index", "file_index", "from_timestamp") if prefix + c not in self._episodes
        ]
        if missing or not self.video_path_template:
            raise self._fail(
                f"episodes metadata lacks {[prefix + c for c in missing]} or info.json its video_path"
            )
        path = self.path / self.video_path_template.format(
            video_key=video_key,
            chunk_index=int(self._episodes[prefix + "chunk_index"][index]),
            file_index=int(self._episodes[prefix + "file_index"][index]),
        )
        if not self.allow_outside_links and not path.resolve().is_relative_to(self.path.resolve()):
            raise self._fail(
                f"video {path} is outside the folder (info.json's video_path); --allow-outside-links"
            )
        return path

    def _check_frame_shape(self, path: Path, video_key: str, frame_shape: tuple[int, ...]) -> None:
        shape = self.features[video_key]["shape"]
        if list(frame_shape) != [shape[0], shape[1], 3] and list(frame_shape) != shape:
            raise DatasetError(f"{path}: frames of shape {list(frame_shape)}, info.json states {shape}")

    def _episode_frames(self, image_key: str, index: int, start: int, stop: int) -> np.ndarray:
        video_key = self._video_keys()[image_key]
        prefix = f"videos/{video_key}/"
        path = self._video_path(video_key, index)
        frames = self._decoded(path)
        first = round(float(self._episodes[prefix + "from_timestamp"][index]) * self.fps)
        timestamps = (
            self._frames["timestamp"][start:stop].reshape(-1) if "timestamp" in self._frames else None
        )
        offsets = (
            np.round(timestamps * self.fps).astype(int) if timestamps is not None else np.arange(stop - start)
        )
        wanted = first + offsets
        if wanted.max() >= len(frames):
            raise DatasetError(
                f"{path}: {len(frames)} frames, but episode {self._episodes['episode_index'][index]} needs frame "
                f"{int(wanted.max())} ({video_key}, from_timestamp {float(self._episodes[prefix + 'from_timestamp'][index]):g} s)"
            )
        self._check_frame_shape(path, video_key, frames.shape[1:])
        return frames[wanted]

    def _decoded(self, path: Path) -> np.ndarray:
        """Every frame of a video file, ``[F, H, W, 3]`` uint8 (decoded once)."""
        if path not in self._videos:
            with self._video(path) as container:
                stream = container.streams.video[0]
                frame_bytes = stream.codec_context.width * stream.codec_context.height * 3
                self._take(stream.frames * frame_bytes, str(path))  # what the container declares
                frames = []
                for frame in container.decode(video=0):  # and what it really holds, frame by frame
                    if len(frames) >= stream.frames:
                        self._take(frame_bytes, str(path))
                    frames.append(frame.to_ndarray(format="rgb24"))
                self._videos[path] = np.stack(frames)
        return self._videos[path]

    @staticmethod
    @contextmanager
    def _video(path: Path) -> Iterator:
        """The PyAV container of video file ``path`` (with a video stream); a decoding failure inside the
        block is a :class:`~dm1.data.DatasetError` naming the file."""
        import av

        if not path.is_file():
            raise DatasetError(f"{path}: no such video file")
        try:
            with av.open(str(path)) as container:
                if not container.streams.video:
                    raise DatasetError(f"{path}: not a decodable video (no video stream)")
                yield container
        except DatasetError:
            raise
        except (av.FFmpegError, ValueError) as err:
            raise DatasetError(f"{path}: not a decodable video ({err})") from None


def _column(table, name: str, file: Path) -> np.ndarray:
    """A parquet column as a numpy array ``[rows, ...]`` (fixed-size or variable lists flattened per row)."""
    import pyarrow as pa
    import pyarrow.compute  # binds pa.compute

    column = table.column(name).combine_chunks()
    if pa.types.is_fixed_size_list(column.type):
        width = column.type.list_size
    elif pa.types.is_list(column.type):
        lengths = pa.compute.unique(pa.compute.list_value_length(column)).to_pylist()
        if len(lengths) > 1:
            raise DatasetError(f"{file}: column {name!r} has rows of different lengths {sorted(lengths)}")
        width = lengths[0] if lengths else 0
    else:
        return column.to_numpy(zero_copy_only=False).reshape(len(column), 1)
    return column.flatten().to_numpy(zero_copy_only=False).reshape(len(column), width)
