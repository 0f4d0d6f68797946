"""Pretrained policies: inference-only checkpoints in a ``zoo/`` folder, described by its manifest.

A zoo entry is ``<zoo>/<name>.pt``, written by :func:`~dm1.train.save_policy_checkpoint` (EMA weights,
normaliser and policy spec; no optimizer state; it loads with ``torch.load(weights_only=True)`` and
evaluates with ``python -m dm1.eval --checkpoint <zoo>/<name>.pt`` like a training checkpoint), and one
row of ``<zoo>/manifest.json``:

- ``name``, ``file``, ``sha256`` (of the file's bytes), ``bytes``;
- ``task``, ``method``, ``sampler``, ``train_steps`` (from the checkpoint);
- ``command``: what trained it; ``commit``: the dm1 commit it was trained at;
- ``training_minutes``: the training wall time (the run's ``train_log.csv``), with the machine in ``machine``;
- ``results``: per evaluation, ``nfe``, ``sampler`` (when the evaluation names it), ``act_steps`` (actions executed per chunk), ``episodes``,
  ``seed``, ``successes``, ``success_rate``, ``success_ci95`` (Wilson), from the evaluation JSON files
  given.

``<zoo>/README.md`` is the manifest as a table, rewritten with it. :func:`verify` checks every row
against its file (present, the recorded hash, at most :data:`MAX_BYTES`, loadable).
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import replace
from pathlib import Path

from dm1.utils.atomic import atomic_path
from dm1.utils.output_lock import lock_output

__all__ = [
    "MANIFEST_NAME",
    "MAX_BYTES",
    "ZooError",
    "add_policy",
    "manifest_table",
    "read_manifest",
    "verify",
]

MANIFEST_NAME = "manifest.json"
#: the largest zoo file accepted (inference-only checkpoints: dm1's low-dim MLP policies ~2 MB, the image
#: CNN policies ~3 MB, Diffusion Policy's narrow U-Net ~5.4 MB)
MAX_BYTES = 8 * 2**20


class ZooError(ValueError):
    """A zoo entry cannot be added or read as asked (a bad name, no results, a foreign manifest...)."""


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def read_manifest(zoo: str | os.PathLike) -> list[dict]:
    """The rows of ``<zoo>/manifest.json`` (``[]`` when there is none)."""
    path = Path(zoo) / MANIFEST_NAME
    if not path.exists():
        return []
    try:
        rows = json.loads(path.read_text())["policies"]
    except (json.JSONDecodeError, KeyError, TypeError) as err:
        raise ZooError(f"{path}: not a dm1 zoo manifest ({type(err).__name__}: {err})") from err
    return rows


def _result_entry(path: Path, task: str | None) -> dict:
    from dm1.eval import read_result

    result = read_result(path)
    if task is not None and result["task"] != task:
        raise ZooError(f"{path}: an evaluation on {result['task']!r}, but the policy was trained on {task!r}")
    return {
        "nfe": result["nfe"],
        "sampler": result.get("sampler"),
        "act_steps": result.get("act_steps"),
        "episodes": result["episodes"],
        "seed": result["seed"],
        "successes": int(sum(result["episode_success"])),
        "success_rate": result["success_rate"],
        "success_ci95": list(result["success_ci95"]),
    }


def add_policy(
    zoo: str | os.PathLike,
    name: str,
    checkpoint: str | os.PathLike,
    *,
    command: str,
    commit: str,
    results: list[str | os.PathLike],
    machine: str,
    training_minutes: float | None = None,
    act_steps: int | None = None,
) -> dict:
    """Write ``<zoo>/<name>.pt`` from the training checkpoint ``checkpoint`` and its manifest row (which
    replaces an earlier row of the same name); returns the row.

    ``results``: evaluation JSON files of this policy (``dm1.eval`` / the recipes' ``eval_nfe<K>.json``);
    ``training_minutes``: default, the training wall time in ``train_log.csv`` beside the checkpoint.
    ``act_steps``: the actions per chunk the entry executes by default (its recipe's, when the training
    checkpoint predates that default; :func:`~dm1.train.save_policy_checkpoint`).
    :class:`ZooError` for a name that is not a plain file stem, a result of another task, or a file over
    :data:`MAX_BYTES` (nothing is kept then); :class:`~dm1.utils.output_lock.OutputInUseError` while
    another process adds to the same zoo."""
    from dm1.train import load_policy, save_policy_checkpoint
    from dm1.train.logs import training_seconds

    if not name or Path(name).name != name or name.startswith(".") or name.endswith(".pt"):
        raise ZooError(f"zoo name must be a plain file stem like 'square_mf_disp', got {name!r}")
    zoo, checkpoint = Path(zoo), Path(checkpoint)
    trained = load_policy(checkpoint)
    entries = [_result_entry(Path(p), trained.spec.task) for p in results]
    if not entries:
        raise ZooError("a zoo row needs at least one evaluation result (results=[...eval_nfe1.json])")
    if training_minutes is None:
        seconds = training_seconds(checkpoint.parent)
        training_minutes = max(seconds.values()) / 60 if seconds else None
    with lock_output(zoo, "zoo"):  # one writer of the manifest at a time
        zoo.mkdir(parents=True, exist_ok=True)
        target = zoo / f"{name}.pt"
        save_policy_checkpoint(
            checkpoint, target, info={"name": name, "command": command, "commit": commit}, act_steps=act_steps
        )
        size = target.stat().st_size
        if size > MAX_BYTES:
            target.unlink()
            raise ZooError(
                f"{checkpoint}: its inference-only checkpoint is {size} bytes, over the zoo's {MAX_BYTES}"
            )
        spec = trained.spec if act_steps is None else replace(trained.spec, act_steps=act_steps)
        row = {
            "name": name,
            "file": target.name,
            "sha256": _sha256(target),
            "bytes": size,
            "task": spec.task,
            "method": spec.method,
            "sampler": spec.sampler,
            "act_steps": spec.act_steps or spec.chunk_len,
            "train_steps": (trained.extra.get("recipe") or {}).get("train_steps"),
            "command": command,
            "commit": commit,
            "machine": machine,
            "training_minutes": None if training_minutes is None else round(training_minutes, 1),
            "results": sorted(entries, key=lambda e: (e["act_steps"] or 0, e["nfe"], e["seed"])),
        }
        rows = [r for r in read_manifest(zoo) if r["name"] != name] + [row]
        _write(zoo, sorted(rows, key=lambda r: r["name"]))
    return row


def _write(zoo: Path, rows: list[dict]) -> None:
    with atomic_path(zoo / MANIFEST_NAME) as tmp:
        Path(tmp).write_text(json.dumps({"policies": rows}, indent=1) + "\n")
    with atomic_path(zoo / "README.md") as tmp:
        Path(tmp).write_text(
            "# dm1 zoo\n\nInference-only policies (`python -m dm1.eval --checkpoint zoo/<file>`); generated from "
            "`manifest.json` by `python -m dm1.zoo`, do not edit.\n\n" + manifest_table(rows) + "\n"
        )


def manifest_table(rows: list[dict]) -> str:
    """The manifest as a markdown table: one line per (policy, evaluation)."""
    lines = [
        "| file | task | method | NFE | act steps | success | 95% CI | episodes (seed) | training min | steps | commit | command |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        for e in row["results"]:
            lo, hi = e["success_ci95"]
            own = e.get("sampler") in (None, row["sampler"])
            nfe = e["nfe"] if own else f"{e['sampler']} {e['nfe']}"  # another sampler than the policy's own
            lines.append(
                f"| {row['file']} | {row['task']} | {row['method']} | {nfe} | {e.get('act_steps', '-')} | "
                f"{e['success_rate']:.2f} ({e['successes']}/{e['episodes']}) | [{lo:.2f}, {hi:.2f}] | "
                f"{e['episodes']} ({e['seed']}) | {row['training_minutes']} | {row['train_steps']} | "
                f"{row['commit']} | `{row['command']}` |"
            )
    return "\n".join(lines)


def verify(zoo: str | os.PathLike) -> list[str]:
    """Problems of ``zoo`` (empty: none): a row whose file is missing, differs from its recorded hash,
    exceeds :data:`MAX_BYTES` or does not load as a policy; a ``.pt`` file without a row."""
    from dm1.train import CheckpointError, load_policy

    zoo, problems = Path(zoo), []
    rows = read_manifest(zoo)
    for row in rows:
        path = zoo / row["file"]
        if not path.is_file():
            problems.append(f"{path}: listed in the manifest, missing")
            continue
        if _sha256(path) != row["sha256"]:
            problems.append(f"{path}: sha256 differs from the manifest's")
        if path.stat().st_size > MAX_BYTES:
            problems.append(f"{path}: {path.stat().st_size} bytes, over {MAX_BYTES}")
        try:
            load_policy(path)
        except CheckpointError as err:
            problems.append(str(err))
    listed = {row["file"] for row in rows}
    problems += [f"{p}: not in the manifest" for p in sorted(zoo.glob("*.pt")) if p.name not in listed]
    return problems
