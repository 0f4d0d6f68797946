"""How far a Transport policy gets: the task's milestones in the observations of its evaluation episodes.

A success rate of 0 says nothing about which phase a two-arm policy fails in. This evaluates a
checkpoint and counts, over the episodes, how many ever show each milestone::

    python recipes/transport_progress.py --checkpoint runs/repro/mf_disp_transport/checkpoint.pt --episodes 10

Milestones, read from the de-normalised low-dim observation (world frame, metres): the lid lifted 5 cm
above where it started; the lid more than 12 cm (in xy) from the hammer; the trash cube above 0.9 m; the
trash in its bin (robosuite's ``trash_in_trash_bin``); the hammer above 0.95 m (out of its bin); the hammer
over the gap between the tables (y > -0.1 m) above 0.95 m; the hammer in the target bin
(``payload_in_target_bin``); success. Prints one JSON line of counts and writes them with the
per-episode flags to ``--out``.
"""

from __future__ import annotations

import argparse
import json

import torch

from dm1.atomic import atomic_path
from dm1.eval import load_policy
from dm1.logging.episodes import OBJECT_STATE_LAYOUTS, observation_pose_slices

_IN_TARGET_BIN, _IN_TRASH_BIN = 27, 28  # offsets of robosuite's in-bin flags inside Transport's object-state


def milestones(observation: torch.Tensor, success: bool) -> dict[str, bool]:
    """The milestones an episode's de-normalised observations ``[T, 59]`` show (module docstring)."""
    frames = observation_pose_slices("transport").frames
    lid, hammer, trash = (observation[:, frames[name][0]] for name in ("lid_handle", "payload", "trash"))
    object_state = observation.shape[-1] - OBJECT_STATE_LAYOUTS["transport"].size
    out_of_bin = hammer[:, 2] > 0.95
    return {
        "lid_lifted": bool((lid[:, 2] > lid[0, 2] + 0.05).any()),
        "lid_off": bool(((lid[:, :2] - hammer[:, :2]).norm(dim=-1) > 0.12).any()),
        "trash_lifted": bool((trash[:, 2] > 0.9).any()),
        "trash_in_bin": bool((observation[:, object_state + _IN_TRASH_BIN] > 0.5).any()),
        "hammer_lifted": bool(out_of_bin.any()),
        "hammer_over_gap": bool((out_of_bin & (hammer[:, 1] > -0.1)).any()),
        "hammer_in_bin": bool((observation[:, object_state + _IN_TARGET_BIN] > 0.5).any()),
        "success": success,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--nfe", type=int, default=1)
    p.add_argument("--seed", type=int, default=100, help="evaluation seed (the recipes' default)")
    p.add_argument("--out", default=None, help="JSON path (default: <checkpoint>_progress_nfe<K>.json)")
    args = p.parse_args()
    loaded = load_policy(args.checkpoint)
    if loaded.spec.task != "transport":
        p.error(f"{args.checkpoint}: trained on {loaded.spec.task!r}, not transport")
    rows = []

    def record(episode) -> None:
        observation = episode.trajectory["next", "observation"][:, -1]  # last frame of the history
        rows.append(
            milestones(loaded.normalizer.denormalize_tensor("observation", observation), episode.success)
        )

    loaded.evaluate(episodes=args.episodes, nfe=args.nfe, seed=args.seed, num_envs=1, episode_callback=record)
    counts = {key: sum(row[key] for row in rows) for key in rows[0]}
    out = args.out or args.checkpoint.removesuffix(".pt") + f"_progress_nfe{args.nfe}.json"
    with atomic_path(out) as tmp:
        tmp.write_text(
            json.dumps({"checkpoint": args.checkpoint, "counts": counts, "episodes": rows}, indent=1)
        )
    print(json.dumps({"episodes": len(rows), **counts}))


if __name__ == "__main__":
    main()
