"""Writes ``tests/fixtures/lerobot_written/``: a small LeRobotDataset v3.0 made by LeRobot's own writer
(``LeRobotDataset.create``, ``add_frame``, ``save_episode``, ``finalize``), for dm1's test that it reads
and trains on a dataset it did not write (``tests/test_lerobot.py``).

Run in this folder's environment (``./setup.sh``), from the repository root:

    HF_HUB_OFFLINE=1 benchmarks/peers/lerobot/.venv/bin/python benchmarks/peers/lerobot/make_fixture.py

Three episodes (20, 24 and 16 frames at 20 fps) of a foreign robot: a 6-D ``observation.state`` and a
4-D ``action`` with LeRobot-style names (not dm1's), and one camera, ``observation.images.front``
(32x32, LeRobot's default AV1 video encoding), whose picture is a bright square that moves with the
state. Beside the folder, ``expected.npz`` holds what was written (float state and action, uint8 frames),
so that dm1's reading is compared with the source, not with itself.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

ROOT = Path("tests/fixtures/lerobot_written")
LENGTHS, SIZE, FPS = (20, 24, 16), 32, 20


def frames(state: np.ndarray) -> np.ndarray:
    """[T, SIZE, SIZE, 3] uint8: a grey background and an 8-pixel square placed by the state's first two
    features, coloured by the third."""
    images = np.full((len(state), SIZE, SIZE, 3), 60, np.uint8)
    for image, s in zip(images, state, strict=True):
        r, c = (np.clip((s[:2] + 1) / 2, 0, 1) * (SIZE - 8)).astype(int)
        image[r : r + 8, c : c + 8] = (200, int(100 + 100 * np.clip(s[2], -1, 1)), 80)
    return images


def main() -> None:
    rng = np.random.default_rng(0)
    features = {
        "observation.state": {"dtype": "float32", "shape": (6,), "names": [f"joint_{i}" for i in range(6)]},
        "action": {"dtype": "float32", "shape": (4,), "names": ["dx", "dy", "dz", "gripper"]},
        "observation.images.front": {
            "dtype": "video",
            "shape": (SIZE, SIZE, 3),
            "names": ["height", "width", "channels"],
        },
    }
    if ROOT.exists():
        shutil.rmtree(ROOT)
    dataset = LeRobotDataset.create(
        "dm1/lerobot_written", FPS, features, robot_type="toy", root=ROOT, use_videos=True
    )
    expected = {"state": [], "action": [], "front": []}
    for length in LENGTHS:
        t = np.linspace(0, 1, length, dtype=np.float32)[:, None]
        start, goal = rng.uniform(-0.8, 0.8, (2, 6)).astype(np.float32)
        state = start + t * (goal - start)
        action = np.concatenate([np.diff(state[:, :3], axis=0, append=state[-1:, :3]) * 10, np.cos(3 * t)], 1)
        action = action.astype(np.float32)
        images = frames(state)
        for s, a, image in zip(state, action, images, strict=True):
            dataset.add_frame(
                {"observation.state": s, "action": a, "observation.images.front": image, "task": "reach"}
            )
        dataset.save_episode()
        for key, value in (("state", state), ("action", action), ("front", images)):
            expected[key].append(value)
    dataset.finalize()
    np.savez_compressed(
        ROOT.parent / "lerobot_written_expected.npz",
        lengths=np.array(LENGTHS),
        **{key: np.concatenate(value) for key, value in expected.items()},
    )
    print(f"wrote {ROOT} ({sum(LENGTHS)} frames) and {ROOT.parent / 'lerobot_written_expected.npz'}")


if __name__ == "__main__":
    main()
