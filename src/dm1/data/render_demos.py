"""Add camera images to low-dim demonstrations by replaying their recorded states.

``render_demos(src, out, cameras, size)`` copies the robomimic file ``src`` to ``out`` and writes
``data/demo_<i>/obs/<camera>_image`` (``uint8 [N, size, size, 3]``, upright, gzip) for every demo. Each
demo's MJCF (``model_file``) is compiled once with bare MuJoCo, and :class:`~dm1.envs.camera.CameraRenderer`
draws each recorded state (``states``, the state before each step) as it draws the evaluation env's live
state. Nothing is simulated, so it costs the frames only (``docs/results.md``, "Image pipeline cost"). ``next_obs`` images are not written: the state after a
demo's last step is not recorded, and dm1 reads ``obs`` only.

The file's ``data`` attrs record what was rendered: ``env_args`` gains robosuite's camera arguments
(robomimic reads them), and ``dm1_render`` is ``{"cameras", "size", "quality"}`` as JSON.
``out`` is written under a temporary name and moved into place when complete.

Command line: ``python -m dm1.data.render_demos data/can_low_dim_200.hdf5 data/can_image.hdf5 --cameras
agentview robot0_eye_in_hand --workers 2``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import shutil
from collections.abc import Sequence
from pathlib import Path

import h5py
import numpy as np
from tqdm import tqdm

from dm1.data.errors import DatasetError
from dm1.envs.camera import CameraRenderer
from dm1.envs.robosuite_gym import image_key
from dm1.envs.robosuite_import import camera_kwargs
from dm1.utils.atomic import atomic_path
from dm1.utils.checks import check_range

__all__ = ["RENDER_ATTR", "render_demo", "render_demos", "rendered_cameras"]

#: ``data`` attribute naming what :func:`render_demos` drew (JSON ``{"cameras", "size", "quality"}``)
RENDER_ATTR = "dm1_render"


def render_demo(
    model_file: str, states: np.ndarray, cameras: Sequence[str], size: int, quality: str = "fast"
) -> dict[str, np.ndarray]:
    """camera -> ``uint8 [N, size, size, 3]``: the images of the ``N`` flattened ``states`` (robosuite's
    ``[time, qpos, qvel]``) in the MJCF ``model_file``."""
    import mujoco

    renderer = CameraRenderer(mujoco.MjModel.from_xml_string(model_file), cameras, size, quality)
    frames = {camera: np.empty((len(states), size, size, 3), np.uint8) for camera in cameras}
    try:
        for t, state in enumerate(states):
            for camera, image in renderer.render(state).items():
                frames[camera][t] = image
    finally:
        renderer.close()
    return frames


def _init_render_worker() -> None:
    # one rasteriser thread per worker: the workers already share the cores between them
    os.environ.setdefault("LP_NUM_THREADS", "1")


def _render_job(job: tuple) -> tuple[str, dict[str, np.ndarray]]:
    name, model_file, states, cameras, size, quality = job
    return name, render_demo(model_file, states, cameras, size, quality)


def rendered_cameras(path: str | Path) -> dict | None:
    """What :func:`render_demos` recorded in ``path`` (``{"cameras", "size", "quality"}``), or ``None``."""
    with h5py.File(path, "r") as file:
        raw = file["data"].attrs.get(RENDER_ATTR)
    return None if raw is None else json.loads(raw)


def _jobs(file: h5py.File, src: Path, cameras, size, quality):
    for name in sorted(file["data"], key=lambda n: int(n.split("_")[-1])):
        group = file["data"][name]
        if "states" not in group or "model_file" not in group.attrs:
            raise DatasetError(f"{src}: data/{name} has no states or model_file to replay")
        existing = [c for c in cameras if f"obs/{image_key(c)}" in group]
        if existing:
            raise DatasetError(f"{src}: data/{name} already has images of {existing}")
        yield name, group.attrs["model_file"], group["states"][()], tuple(cameras), size, quality


def render_demos(
    src: str | Path,
    out: str | Path,
    cameras: Sequence[str],
    size: int = 84,
    *,
    quality: str = "fast",
    workers: int = 1,
    progress: bool = True,
) -> Path:
    """Write ``src`` plus ``obs/<camera>_image`` of every demo to ``out`` (see the module docstring).

    Args:
        src: robomimic HDF5 file with ``states`` and ``model_file`` per demo (what :mod:`dm1.experts` writes).
        out: destination; must differ from ``src``.
        cameras: camera names of the task's model, e.g. ``("agentview", "robot0_eye_in_hand")``.
        size: image side in pixels.
        quality: a key of :data:`~dm1.envs.camera.RENDER_QUALITIES`.
        workers: processes rendering demos (``spawn``; each opens its own GL context).
        progress: show a tqdm bar.

    Raises:
        DatasetError: naming the file and demo when a demo has no states or already has one of the images.
    """
    src, out = Path(src), Path(out)
    if not cameras:
        raise ValueError("render_demos needs at least one camera")
    if src.resolve() == out.resolve():
        raise ValueError(f"render_demos writes a new file: out must differ from src ({src})")
    check_range("workers", workers, low=1)
    with atomic_path(out) as tmp:
        shutil.copyfile(src, tmp)
        with h5py.File(tmp, "r+") as file:
            jobs = list(_jobs(file, src, cameras, size, quality))
            pool = mp.get_context("spawn").Pool(workers, _init_render_worker) if workers > 1 else None
            try:
                results = pool.imap(_render_job, jobs) if pool else map(_render_job, jobs)
                for name, frames in tqdm(results, total=len(jobs), desc="render", disable=not progress):
                    for camera, images in frames.items():
                        file["data"][name].create_dataset(
                            f"obs/{image_key(camera)}", data=images, compression="gzip", compression_opts=4
                        )
            finally:
                if pool:
                    pool.terminate()
                    pool.join()
            data = file["data"]
            env_args = json.loads(data.attrs["env_args"])
            env_args["env_kwargs"].update(camera_kwargs(cameras, size))
            data.attrs["env_args"] = json.dumps(env_args)
            data.attrs[RENDER_ATTR] = json.dumps({"cameras": list(cameras), "size": size, "quality": quality})
    return out


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m dm1.data.render_demos", description=__doc__.split("\n")[0]
    )
    parser.add_argument("src", type=Path, help="low-dim robomimic file with states")
    parser.add_argument("out", type=Path, help="destination .hdf5")
    parser.add_argument("--cameras", nargs="+", required=True)
    parser.add_argument("--size", type=int, default=84)
    parser.add_argument("--quality", default="fast", choices=("fast", "full"))
    parser.add_argument("--workers", type=int, default=1)
    args = parser.parse_args(argv)
    render_demos(args.src, args.out, args.cameras, args.size, quality=args.quality, workers=args.workers)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
