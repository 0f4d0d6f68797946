"""How far a policy gets: the task's milestones in the observations of its evaluation episodes.

A success rate says nothing about which phase a policy fails in. This evaluates a checkpoint and counts,
over the episodes, how many ever show each milestone of its task (Transport and Square)::

    python studies/task_progress.py --checkpoint runs/repro/mf_disp_transport/checkpoint.pt --episodes 10

Milestones, read from the de-normalised low-dim observation (world frame, metres):

- Transport: the lid lifted 5 cm above where it started; the lid more than 12 cm (in xy) from the
  hammer; the trash cube above 0.9 m; the trash in its bin (robosuite's ``trash_in_trash_bin``); the
  hammer above 0.95 m (out of its bin); the hammer over the gap between the tables (y > -0.1 m) above
  0.95 m; the hammer in the target bin (``payload_in_target_bin``); success.
- Square: the gripper closed (finger opening below 1 cm) while the nut lies on the table (a grasp
  that missed: the demonstrations never show one, so what follows is out of their distribution); the
  nut lifted 5 cm off the table; the lifted nut within 3 cm (in xy) of the peg; the nut down on the peg
  (within 3 cm, below 0.85 m); success.

Prints one JSON line of counts and writes them with the per-episode flags to ``--out``. Several
checkpoints give a curve: one JSON next to each (kept, so that an interrupted curve resumes; a point is
reused only for the same checkpoint bytes, NFE, seed and episode count) and a markdown table of the
counts::

    python studies/task_progress.py --checkpoint runs/mf_disp_transport/snapshots/step_*.pt
"""

from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path

import torch

from dm1.data.normalize import MinMaxNormalizer
from dm1.eval import EvalSetup, evaluate, load_policy
from dm1.rollout_log.episodes import observation_pose_slices
from dm1.tasks import get_task
from dm1.utils.atomic import atomic_path

_IN_TARGET_BIN, _IN_TRASH_BIN = 27, 28  # offsets of robosuite's in-bin flags inside Transport's object-state
#: task -> milestone names, in the order the task reaches them
MILESTONES = {
    "transport": (
        "lid_lifted",
        "lid_off",
        "trash_lifted",
        "trash_in_bin",
        "hammer_lifted",
        "hammer_over_gap",
        "hammer_in_bin",
        "success",
    ),
    "square": ("grasp_missed", "nut_lifted", "nut_over_peg", "nut_on_peg", "success"),
}
_TABLE_Z = 0.83  # m: Square's table top, where the nut rests
_PEG = torch.tensor([0.23, 0.10])  # m: Square's peg 1 (robosuite's fixed placement, about)


def milestones(task: str, observation: torch.Tensor, success: bool) -> dict[str, bool]:
    """The milestones of ``task`` an episode's de-normalised observations ``[T, obs_dim]`` show."""
    return _MILESTONE_FNS[task](observation, success)


def square_milestones(observation: torch.Tensor, success: bool) -> dict[str, bool]:
    """Square's milestones in an episode's de-normalised observations ``[T, 23]`` (module docstring)."""
    frames = observation_pose_slices("square").frames
    nut = observation[:, frames["SquareNut"][0]]
    opening = observation[:, 7] - observation[:, 8]  # robot0_gripper_qpos: the two fingers
    on_table, lifted = nut[:, 2] < _TABLE_Z + 0.01, nut[:, 2] > _TABLE_Z + 0.05
    near_peg = (nut[:, :2] - _PEG).norm(dim=-1) < 0.03
    return {
        "grasp_missed": bool((on_table & (opening < 0.01)).any()),
        "nut_lifted": bool(lifted.any()),
        "nut_over_peg": bool((lifted & near_peg).any()),
        "nut_on_peg": bool((near_peg & (nut[:, 2] < 0.85)).any()),
        "success": success,
    }


def transport_milestones(observation: torch.Tensor, success: bool) -> dict[str, bool]:
    """Transport's milestones in an episode's de-normalised observations ``[T, 59]`` (module docstring)."""
    frames = observation_pose_slices("transport").frames
    lid, hammer, trash = (observation[:, frames[name][0]] for name in ("lid_handle", "payload", "trash"))
    object_state = observation.shape[-1] - get_task("transport").object_state.size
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


_MILESTONE_FNS = {"transport": transport_milestones, "square": square_milestones}


def milestone_recorder(task: str, normalizer: MinMaxNormalizer, rows: list):
    """An evaluation episode callback appending the milestones of ``task`` each episode reached to
    ``rows`` (``normalizer`` maps the policy's observations back to the world frame)."""
    if task not in MILESTONES:
        raise SystemExit(f"no milestones for task {task!r}; tasks with milestones: {sorted(MILESTONES)}")

    def record(episode) -> None:
        observation = episode.trajectory["next", "observation"][:, -1]  # last frame of the history
        obs = normalizer.denormalize_tensor("observation", observation)
        rows.append(milestones(task, obs, episode.success))

    return record


def progress(checkpoint: str, episodes: int, nfe: int, seed: int) -> dict:
    """Evaluate ``checkpoint``: its settings, success rate and 95% interval, the milestone ``counts`` and
    the per-episode flags (``episodes``)."""
    loaded = load_policy(checkpoint)
    rows: list[dict[str, bool]] = []
    record = milestone_recorder(loaded.spec.task, loaded.normalizer, rows)
    setup = EvalSetup.for_policy(loaded, episodes=episodes, nfe=nfe, seed=seed, num_envs=1)
    result = evaluate(loaded.policy, setup, episode_callback=record)
    counts = {key: sum(row[key] for row in rows) for key in rows[0]}
    success = {"success_rate": result.success_rate, "success_ci95": list(result.success_ci95)}
    run = {"checkpoint": checkpoint, "checkpoint_sha256": file_sha256(checkpoint), "nfe": nfe, "seed": seed}
    run["task"] = loaded.spec.task
    return {**run, **success, "counts": counts, "episodes": rows}


def file_sha256(path: str) -> str:
    """SHA-256 of the file at ``path``."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def finished(out: Path, checkpoint: str, episodes: int, nfe: int, seed: int) -> dict | None:
    """The result stored at ``out`` if it was made from this checkpoint file (same bytes: a resumed
    run's ``checkpoint.pt`` is not the one evaluated before) with these settings."""
    if not out.exists():
        return None
    result = json.loads(out.read_text())
    same = result.get("nfe") == nfe and result.get("seed") == seed and len(result["episodes"]) == episodes
    return result if same and result.get("checkpoint_sha256") == file_sha256(checkpoint) else None


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", required=True, nargs="+", help="one or more checkpoints (a curve)")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--nfe", type=int, default=1)
    p.add_argument("--seed", type=int, default=100, help="evaluation seed (the recipes' default)")
    p.add_argument(
        "--out",
        default=None,
        help="JSON path, one checkpoint only (default: <checkpoint>_progress_nfe<K>.json)",
    )
    args = p.parse_args(argv)
    if args.out and len(args.checkpoint) > 1:
        p.error("--out names one file: give one --checkpoint, or leave --out out")
    torch.set_num_threads(1)
    table, names = [], None
    for checkpoint in args.checkpoint:
        out = Path(args.out or checkpoint.removesuffix(".pt") + f"_progress_nfe{args.nfe}.json")
        result = None if args.out else finished(out, checkpoint, args.episodes, args.nfe, args.seed)
        if result is None:
            result = progress(checkpoint, args.episodes, args.nfe, args.seed)
            with atomic_path(out) as tmp:
                tmp.write_text(json.dumps(result, indent=1))
        task = result.get("task", "transport")  # points stored before Square had milestones
        if names is None:
            names = MILESTONES[task]
            table = ["| checkpoint | episodes | " + " | ".join(names) + " |", "|---" * (len(names) + 2) + "|"]
        elif MILESTONES[task] != names:
            raise SystemExit(f"{checkpoint}: a {task} policy; a table holds one task's checkpoints")
        counts = result["counts"]
        print(
            json.dumps({"checkpoint": checkpoint, "episodes": len(result["episodes"]), **counts}), flush=True
        )
        table.append(
            f"| {checkpoint} | {len(result['episodes'])} | "
            + " | ".join(str(counts[k]) for k in names)
            + " |"
        )
    print("\n".join(table))


if __name__ == "__main__":
    main()
