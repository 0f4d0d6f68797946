"""What an image observation costs on this machine: the numbers behind the image pipeline's defaults.

For one task (Can by default), on one scene, after ``--warmup`` frames each, the median per call of:

- ``step_low_dim``: a robosuite env step without cameras;
- ``step_robosuite_<cams>``: a robosuite env step with robosuite's own camera observations (full quality);
- ``frame_<camera>_<quality>``: one :class:`~dm1.envs.camera.CameraRenderer` frame per camera and quality
  (the state forwarded in the renderer's own data, then drawn);
- ``frame_all_fast``: one frame of every camera at fast quality, what the evaluation env and
  :func:`~dm1.data.render_demos.render_demo` pay per step;
- ``compile_model``: compiling a demo's MJCF with bare MuJoCo (once per replayed demo);
- ``fast_vs_full_pixel_diff``: mean absolute pixel difference (0-255) of a fast and a full frame.

Writes ``benchmarks/out/render_cost_<task>.json`` with the machine, ``MUJOCO_GL`` and thread count.
Command: ``OMP_NUM_THREADS=1 MUJOCO_GL=egl python benchmarks/render_cost.py --task can``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

CAMERAS = ("agentview", "robot0_eye_in_hand")


def _median_ms(fn, repeats: int, warmup: int) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", default="can")
    parser.add_argument("--size", type=int, default=84)
    parser.add_argument("--repeats", type=int, default=60)
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out"))
    args = parser.parse_args()

    import mujoco
    import torch

    from dm1.envs.camera import RENDER_QUALITIES, CameraRenderer
    from dm1.envs.robosuite_import import make_robosuite
    from dm1.tasks import get_task

    task = get_task(args.task)
    rng = np.random.default_rng(0)
    results: dict[str, float] = {}

    def stepper(env):
        low, high = env.action_spec
        return lambda: env.step(rng.uniform(low, high) * 0.1)

    env = make_robosuite(task, (), args.size, seed=0)
    env.reset()
    results["step_low_dim"] = _median_ms(stepper(env), args.repeats, args.warmup)
    for cams in ((CAMERAS[1],), CAMERAS):
        cam_env = make_robosuite(task, cams, args.size, seed=0)
        cam_env.reset()
        results[f"step_robosuite_{'+'.join(cams)}"] = _median_ms(stepper(cam_env), args.repeats, args.warmup)
        cam_env.close()

    model, state = env.sim.model._model, env.sim.get_state().flatten()
    frames = {}
    for quality in RENDER_QUALITIES:
        for camera in CAMERAS:
            renderer = CameraRenderer(model, (camera,), args.size, quality)
            results[f"frame_{camera}_{quality}"] = _median_ms(
                lambda r=renderer: r.render(state), args.repeats, args.warmup
            )
            frames[camera, quality] = renderer.render(state)[camera].astype(np.int16)
            renderer.close()
    results["fast_vs_full_pixel_diff"] = float(
        np.mean([np.abs(frames[c, "fast"] - frames[c, "full"]).mean() for c in CAMERAS])
    )
    renderer = CameraRenderer(model, CAMERAS, args.size)
    results["frame_all_fast"] = _median_ms(lambda: renderer.render(state), args.repeats, args.warmup)
    renderer.close()
    xml = env.sim.model.get_xml()
    results["compile_model"] = _median_ms(lambda: mujoco.MjModel.from_xml_string(xml), 5, 1)
    env.close()

    report = {
        "task": args.task,
        "size": args.size,
        "ms": results,
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "MUJOCO_GL": os.environ.get("MUJOCO_GL"),
        "torch_threads": torch.get_num_threads(),
        "command": f"MUJOCO_GL={os.environ.get('MUJOCO_GL')} python benchmarks/render_cost.py --task {args.task}",
    }
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"render_cost_{args.task}.json"
    path.write_text(json.dumps(report, indent=2) + "\n")
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
