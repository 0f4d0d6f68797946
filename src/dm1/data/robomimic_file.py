"""Validated reading of robomimic HDF5 files with h5py.

Layout read (robomimic's): ``data/<demo>/actions`` float ``[N, A]``, ``data/<demo>/obs/<key>`` (low-dim
float ``[N, D]`` or ``[N]``; images uint8 ``[N, H, W, 3]``), optional demo attribute ``num_samples``,
``data`` attribute ``env_args`` (JSON string) and optional ``mask/<split>`` arrays of demo names (bytes).
Rewards, dones, states and ``next_obs`` are not read. Every problem, including h5py's own errors on
unreadable or truncated files, is raised as :class:`~dm1.data.errors.DatasetError` naming the file and
the group, demo or key at fault.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from dm1.data.bounded_read import read_attribute
from dm1.data.errors import DatasetError
from dm1.utils.memory_budget import check_declared_size

__all__ = [
    "ROBOSUITE_TO_FILE_KEYS",
    "Demo",
    "RobomimicFile",
    "check_same_shapes",
    "file_obs_key",
    "open_demonstrations",
]

ROBOSUITE_TO_FILE_KEYS = {"object-state": "object"}
"""robosuite observation keys that robomimic files store under another name."""


def file_obs_key(key: str) -> str:
    """The name under which robomimic files store robosuite observation ``key`` (``object-state`` ->
    ``object``; other keys unchanged)."""
    return ROBOSUITE_TO_FILE_KEYS.get(key, key)


@dataclass(frozen=True)
class Demo:
    """One demonstration read into memory.

    Attributes:
        name: the demo's group name in ``data`` (``"demo_0"``...).
        actions: float32 ``[N, action_dim]``.
        low_dim: ``{key: float32 [N, D_key]}`` for the requested low-dim keys, in request order (``[N]``
            entries become ``[N, 1]``).
        images: ``{key: uint8 [N, H, W, 3]}`` for the requested image keys (channel-last, as stored).
    """

    name: str
    actions: np.ndarray
    low_dim: dict[str, np.ndarray]
    images: dict[str, np.ndarray]

    def __len__(self) -> int:
        return self.actions.shape[0]

    def feature_shapes(self) -> dict[str, tuple[int, ...]]:
        """Per-step shape of every array: ``{"actions": (A,), <key>: (D,) or (H, W, 3)}``."""
        arrays = {"actions": self.actions, **self.low_dim, **self.images}
        return {key: array.shape[1:] for key, array in arrays.items()}


def check_same_shapes(path: Path, demos: Sequence[Demo], where: str = "") -> None:
    """Raises DatasetError naming ``path`` and both demos (``where`` + name, e.g. ``"data/demo_0"``) when a
    key's per-step shape differs between two of ``demos`` (keys a demo lacks, e.g. images read for some
    demos only, are not compared)."""
    reference: dict[str, tuple[str, tuple[int, ...]]] = {}
    for demo in demos:
        for key, shape in demo.feature_shapes().items():
            first_name, first_shape = reference.setdefault(key, (demo.name, shape))
            if shape != first_shape:
                raise DatasetError(
                    f"{path}: '{where}{demo.name}' {key} has per-step shape {shape} but '{where}{first_name}' "
                    f"has {first_shape}"
                )


def open_demonstrations(path: str | Path, allow_outside_links: bool = False):
    """The demonstrations at ``path``: a :class:`RobomimicFile`, or a
    :class:`~dm1.data.lerobot_folder.LeRobotFolder` for a LeRobotDataset folder (same interface).
    ``allow_outside_links``: read data that the file or folder only points to (refused by default)."""
    from dm1.data.lerobot_folder import LeRobotFolder, is_lerobot_folder

    if is_lerobot_folder(path):
        return LeRobotFolder(path, allow_outside_links=allow_outside_links)
    return RobomimicFile(path, allow_outside_links=allow_outside_links)


def _check_frames(fail, where: str, dtype: np.dtype, shape: tuple[int, ...]) -> None:
    """``fail(message)`` is raised unless frames of ``dtype`` and ``shape`` are uint8 ``[N, H, W, 3]``."""
    if dtype != np.uint8 or len(shape) != 4 or shape[-1] != 3:
        raise fail(f"'{where}' must be uint8 [N, H, W, 3], got {dtype} {shape}")


def _demo_sort_key(name: str) -> tuple[int, int, str]:
    """Orders ``demo_2`` before ``demo_10`` (robomimic's numeric order); other names after, by name."""
    match = re.fullmatch(r"demo_(\d+)", name)
    return (0, int(match.group(1)), name) if match else (1, 0, name)


def _is_image(ds: h5py.Dataset) -> bool:
    return ds.dtype == np.uint8 and ds.ndim == 4 and ds.shape[-1] == 3


def _is_low_dim(ds: h5py.Dataset) -> bool:
    return ds.dtype.kind == "f" and ds.ndim in (1, 2)


class RobomimicFile:
    """A robomimic HDF5 file open for reading; the header is validated on opening.

    Use as a context manager (``with RobomimicFile(path) as f: ...``) or call :meth:`close`.

    Attributes:
        path: the file.
        env_args: the parsed ``data.attrs["env_args"]`` dict, or ``None`` when the attribute is absent.
        env_name: ``env_args["env_name"]`` or ``None``.
        demo_names: every demo in ``data``, in robomimic's numeric order.
        masks: ``{split: demo names}`` from the ``mask`` group (empty when the file has none).

    Args:
        path: the file.
        allow_outside_links: read members whose data lives in another file (HDF5 external links, virtual
            datasets with sources in other files). Refused by default: dm1 trains on the file it is given.

    Raises:
        DatasetError: the file is missing, not HDF5, truncated, lacks ``data`` or demos, has a malformed
            ``env_args`` or mask, or (unless allowed) a member whose data lives in another file.
    """

    def __init__(self, path: str | Path, allow_outside_links: bool = False) -> None:
        self.path = Path(path)
        self._declared_bytes = 0  # of the arrays read so far (the memory budget's count)
        if not self.path.is_file():
            raise DatasetError(f"{self.path}: no such file")
        with self._errors("open the file as HDF5"):
            self._file = h5py.File(self.path, "r")
        try:
            if not allow_outside_links:
                with self._errors("list the file's members"):
                    self._refuse_outside_references()
            with self._errors("read the 'data' group"):
                self._data = self._group(self._file, "data")
                self.env_args = self._read_env_args()
                self.demo_names = self._read_demo_names()
            with self._errors("read the 'mask' group"):
                self.masks = self._read_masks()
        except BaseException:
            self._file.close()
            raise
        self.env_name = self.env_args.get("env_name") if self.env_args else None

    def __enter__(self) -> RobomimicFile:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._file.close()

    def _refuse_outside_references(self) -> None:
        """:class:`DatasetError` naming the first member whose data would come from outside this file: an
        external link (its target file and path) or a virtual dataset with a source in another file."""
        outside: list[str] = []

        def check(name: str, link) -> int | None:
            if isinstance(link, h5py.ExternalLink):
                outside.append(f"'{name}' is an external link to {link.filename}:{link.path}")
                return 1  # stop: nothing beyond it is read
            if isinstance(link, h5py.HardLink):
                member = self._file.get(name)
                if isinstance(member, h5py.Dataset) and member.is_virtual:
                    files = sorted({source.file_name for source in member.virtual_sources()} - {"."})
                    if files:
                        outside.append(f"'{name}' is a virtual dataset reading {', '.join(files)}")
                        return 1
            return None

        self._file.visititems_links(check)
        if outside:
            raise self._fail(
                f"{outside[0]}: dm1 reads only the file it is given (--allow-outside-links to read it anyway)"
            )

    @contextmanager
    def _errors(self, what: str) -> Iterator[None]:
        """Re-raises h5py/numpy errors (bad bytes, missing members...) as DatasetError naming the file."""
        try:
            yield
        except DatasetError:
            raise
        except (OSError, KeyError, ValueError, TypeError, RuntimeError, SystemError) as err:
            # SystemError: what h5py raises when a damaged name fails inside one of its visit callbacks
            raise DatasetError(f"{self.path}: cannot {what}: {type(err).__name__}: {err}") from err

    def _fail(self, message: str) -> DatasetError:
        return DatasetError(f"{self.path}: {message}")

    def _member(self, group: h5py.Group, key: str, kind: type) -> h5py.Group | h5py.Dataset:
        where = f"{group.name.strip('/')}/{key}".lstrip("/")
        if key not in group:
            raise self._fail(f"missing {kind.__name__.lower()} '{where}'")
        member = group[key]
        if not isinstance(member, kind):
            raise self._fail(f"'{where}' is not a {kind.__name__.lower()}")
        return member

    def _group(self, group: h5py.Group, key: str) -> h5py.Group:
        return self._member(group, key, h5py.Group)

    def _dataset(self, group: h5py.Group, key: str) -> h5py.Dataset:
        return self._member(group, key, h5py.Dataset)

    def _read_env_args(self) -> dict | None:
        if "env_args" not in self._data.attrs:
            return None
        raw = read_attribute(self.path, "data", "env_args")  # with a deadline: libhdf5 can hang here
        try:
            env_args = json.loads(str(raw))
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise self._fail(f"data.attrs['env_args'] is not valid JSON: {err}") from err
        if not isinstance(env_args, dict) or not isinstance(env_args.get("env_name", ""), str):
            raise self._fail("data.attrs['env_args'] must be a JSON object with a string 'env_name'")
        return env_args

    def _read_demo_names(self) -> list[str]:
        names = sorted(self._data, key=_demo_sort_key)
        if not names:
            raise self._fail("the 'data' group holds no demos")
        for name in names:
            self._group(self._data, name)
        return names

    def _read_masks(self) -> dict[str, list[str]]:
        if "mask" not in self._file:
            return {}
        masks = {}
        for split in self._group(self._file, "mask"):
            ds = self._dataset(self._file["mask"], split)
            if ds.dtype.kind not in "SUO" or ds.ndim != 1:
                raise self._fail(
                    f"'mask/{split}' must be a 1-D array of demo names, got {ds.dtype} {ds.shape}"
                )
            if ds.size > len(self.demo_names):
                raise self._fail(
                    f"'mask/{split}' lists {ds.size} names, more than the {len(self.demo_names)} demos"
                )
            names = [n.decode() if isinstance(n, bytes) else str(n) for n in ds[()]]
            repeated = sorted({n for n in names if names.count(n) > 1}, key=_demo_sort_key)
            if repeated:
                raise self._fail(f"'mask/{split}' names demos more than once: {repeated[:5]}")
            unknown = sorted(set(names) - set(self.demo_names))
            if unknown:
                raise self._fail(f"'mask/{split}' names demos absent from 'data': {unknown[:5]}")
            if not names:
                raise self._fail(f"'mask/{split}' is empty (a split names at least one demo)")
            masks[split] = sorted(names, key=_demo_sort_key)
        for train in [split for split in masks if split.endswith("train")]:
            valid = train[: -len("train")] + "valid"  # robomimic's pairs: train/valid, 20_percent_train/...
            shared = sorted(set(masks[train]) & set(masks.get(valid, ())), key=_demo_sort_key)
            if shared:
                raise self._fail(f"'mask/{train}' and 'mask/{valid}' share demos: {shared[:5]}")
        return masks

    def available_obs_keys(self, demo: str | None = None) -> tuple[list[str], list[str]]:
        """``(low_dim_keys, image_keys)`` found in ``data/<demo>/obs`` (default: the first demo), in the
        file's (alphabetical) order. Low-dim: float ``[N]``/``[N, D]``; image: uint8 ``[N, H, W, 3]``."""
        demo = self.demo_names[0] if demo is None else demo
        with self._errors(f"list the observations of 'data/{demo}/obs'"):
            obs = self._group(self._group(self._data, demo), "obs")
            members = {k: obs[k] for k in obs if isinstance(obs[k], h5py.Dataset)}
            return (
                [k for k, ds in members.items() if _is_low_dim(ds)],
                [k for k, ds in members.items() if _is_image(ds)],
            )

    def read_demo(self, name: str, low_dim_keys: Sequence[str], image_keys: Sequence[str] = ()) -> Demo:
        """Reads and validates one demo: float actions ``[N, A]`` (N >= 1, all finite, ``num_samples`` == N
        when present), the low-dim keys (float, ``[N]`` or ``[N, D]``, finite) and image keys (uint8
        ``[N, H, W, 3]``).

        Raises:
            DatasetError: naming the demo and key at fault; a missing observation key lists those available.
        """
        with self._errors(f"read demo 'data/{name}'"):
            group = self._group(self._data, name)
            actions = self._read_array(group, "actions", kind="f", ndims=(2,))
            n = actions.shape[0]
            if n == 0 or actions.shape[1] == 0:
                raise self._fail(f"'data/{name}/actions' is empty (shape {actions.shape})")
            num_samples = group.attrs.get("num_samples")
            if num_samples is not None and int(np.asarray(num_samples).reshape(-1)[0]) != n:
                raise self._fail(f"'data/{name}' attr num_samples={num_samples} but actions has {n} steps")
            obs = self._group(group, "obs")
            self._check_keys_present(obs, [*low_dim_keys, *image_keys])
            low_dim = {
                key: self._read_array(obs, key, kind="f", ndims=(1, 2), length=n).reshape(n, -1)
                for key in low_dim_keys
            }
            images = {key: self._read_array(obs, key, kind="u", ndims=(4,), length=n) for key in image_keys}
        for key, image in images.items():
            _check_frames(self._fail, f"data/{name}/obs/{key}", image.dtype, image.shape)
        return Demo(
            name=name,
            actions=actions.astype(np.float32),
            low_dim={key: array.astype(np.float32) for key, array in low_dim.items()},
            images=images,
        )

    def image_shapes(self, name: str, image_keys: Sequence[str]) -> dict[str, tuple[int, ...]]:
        """The frame shape ``(H, W, 3)`` of each image key of demo ``name``, from the file's header only
        (no pixel is read), with :meth:`read_demo`'s checks: uint8 ``[N, H, W, 3]``, N its actions' length.

        Raises:
            DatasetError: naming the demo and key at fault.
        """
        with self._errors(f"read demo 'data/{name}'"):
            group = self._group(self._data, name)
            n = self._dataset(group, "actions").shape[0]
            obs = self._group(group, "obs")
            self._check_keys_present(obs, image_keys)
            datasets = {key: self._checked(obs, key, kind="u", ndims=(4,), length=n) for key in image_keys}
        for key, ds in datasets.items():
            _check_frames(self._fail, f"data/{name}/obs/{key}", ds.dtype, ds.shape)
        return {key: tuple(ds.shape[1:]) for key, ds in datasets.items()}

    def read_demos(
        self, names: Sequence[str], low_dim_keys: Sequence[str], image_keys: Sequence[str] = ()
    ) -> list[Demo]:
        """:meth:`read_demo` for each name, checking (:meth:`check_same_shapes`) that all demos have the same
        per-step action, observation and image shapes.

        Raises:
            DatasetError: also when a shape differs between demos (naming both demos).
        """
        demos = [self.read_demo(name, low_dim_keys, image_keys) for name in names]
        self.check_same_shapes(demos)
        return demos

    def check_same_shapes(self, demos: Sequence[Demo]) -> None:
        """:func:`check_same_shapes` for this file's ``data/<demo>`` groups."""
        check_same_shapes(self.path, demos, "data/")

    def _check_keys_present(self, obs: h5py.Group, keys: Sequence[str]) -> None:
        missing = [key for key in keys if key not in obs]
        if missing:
            raise self._fail(
                f"observation key(s) {missing} absent from '{obs.name.strip('/')}'; available: {sorted(obs)}"
            )

    def _checked(
        self, group: h5py.Group, key: str, kind: str, ndims: tuple[int, ...], length: int | None = None
    ) -> h5py.Dataset:
        """The dataset ``group[key]``, refused unless of dtype kind ``kind`` ('f' float, 'u' unsigned) with
        ``ndim`` in ``ndims`` and ``length`` rows when given (its header only)."""
        ds = self._dataset(group, key)
        where = f"'{ds.name.strip('/')}'"
        if ds.dtype.kind != kind:
            expected = "floating-point" if kind == "f" else "unsigned integer"
            raise self._fail(f"{where} must be {expected}, got dtype {ds.dtype}")
        if ds.ndim not in ndims:
            raise self._fail(f"{where} must have {' or '.join(map(str, ndims))} dims, got shape {ds.shape}")
        if length is not None and ds.shape[0] != length:
            raise self._fail(f"{where} has {ds.shape[0]} steps but the demo has {length} actions")
        return ds

    def _read_array(
        self, group: h5py.Group, key: str, kind: str, ndims: tuple[int, ...], length: int | None = None
    ) -> np.ndarray:
        """:meth:`_checked`'s dataset read as an array; float arrays come back as float32 and must be
        finite in it."""
        ds = self._checked(group, key, kind, ndims, length)
        where = f"'{ds.name.strip('/')}'"
        self._declared_bytes += ds.size * ds.dtype.itemsize  # everything read stays in memory: the sum counts
        check_declared_size(self._declared_bytes, f"{self.path}: reading {where} brings what the file")
        array = ds[()]
        if kind == "f":
            with np.errstate(over="ignore"):
                array = array.astype(np.float32)  # what the dataset keeps: a float64 beyond 3.4e38 is inf
            if not np.isfinite(array).all():
                raise self._fail(f"{where} contains NaN or infinite values (as float32)")
        return array
