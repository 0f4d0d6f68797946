"""Behaviour fingerprint for refactors: run it before and after, and compare the two JSON files.

Each of the presets ``mf``, ``mf_disp``, ``mf_cos``, ``sc``, ``rf`` trains 200 steps on 5 scripted Lift
demonstrations (seed 0, 1 torch thread) and is evaluated on 3 episodes at 1 NFE; the fingerprint is
the SHA-256 over every tensor of the checkpoint (weights, EMA, optimizer state) and the evaluation's
episode lengths and returns. Demonstrations are generated into DATA once and reused, so run both sides
with the same DATA (and compare freshly generated demonstrations separately, as the 0.2.0 note did)::

    MUJOCO_GL=egl python tests/behaviour_fingerprint.py /tmp/fp/before /tmp/fp/data    # old code
    MUJOCO_GL=egl python tests/behaviour_fingerprint.py /tmp/fp/after /tmp/fp/data     # new code
    diff /tmp/fp/before/fingerprint.json /tmp/fp/after/fingerprint.json

About 5 minutes on one core.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import torch

from dm1.recipe import run
from dm1.recipe.presets import preset

PRESETS = ("mf", "mf_disp", "mf_cos", "sc", "rf")


def tensors(obj, prefix: str = ""):
    """``(path, tensor)`` for every tensor of a nested checkpoint, in a fixed order."""
    if isinstance(obj, torch.Tensor):
        yield prefix, obj
    elif isinstance(obj, dict):
        for key in sorted(obj, key=str):
            yield from tensors(obj[key], f"{prefix}/{key}")
    elif isinstance(obj, list | tuple):
        for i, value in enumerate(obj):
            yield from tensors(value, f"{prefix}/{i}")


def main(out: Path, data: Path) -> dict:
    torch.set_num_threads(1)
    prints = {}
    for name in PRESETS:
        recipe = preset(name, "lift").with_(
            demos=5, train_steps=200, batch_size=64, warmup_steps=20, nfe=(1,), eval_episodes=3,
            max_episode_steps=60, num_envs=1, seed=0,
        )  # fmt: skip
        [result] = run(recipe, out / name, data)
        digest = hashlib.sha256()
        for key, tensor in tensors(torch.load(out / name / "checkpoint.pt", weights_only=True)):
            digest.update(key.encode())
            digest.update(tensor.detach().contiguous().cpu().numpy().tobytes())
        prints[name] = {
            "tensors": digest.hexdigest(),
            "episode_length": result["episode_length"],
            "episode_return": result["episode_return"],
        }
    (out / "fingerprint.json").write_text(json.dumps(prints, indent=1))
    return prints


if __name__ == "__main__":
    print(json.dumps(main(Path(sys.argv[1]), Path(sys.argv[2])), indent=1))
