"""The fault trial of issue 24, kept: damaged inputs through every command, damaged MCAP logs through both
readers. Each outcome is one of ``clear error`` (one line, exit 2 or 3), ``harmless`` (the input loads
as exactly what was saved), ``traceback``, ``silently accepted`` or ``hang``; the last three must not
happen. Counts are ``make test``'s times ``pytest --fuzz-scale N``; ``-s`` prints the table's rows
(``docs/results.md``, "Does dm1 refuse what it cannot trust?")."""

from __future__ import annotations

import collections
import contextlib
import json
import pickle
import random
import signal
import warnings

import numpy as np
import pytest
import torch

import dm1.deploy.export
import dm1.eval.cli
import dm1.recipe
from dm1.recipe import Recipe, load_dataset, train_policy
from dm1.train import CheckpointError, load_policy
from dm1.zoo.__main__ import main as zoo_main
from fuzz_scale import fuzz_scale
from robomimic_fixture import write_robomimic

RANDOM_MUTANTS = 10 * fuzz_scale()  # per command, besides the fixed kinds
MCAP_MUTANTS = 30 * fuzz_scale()
DEADLINE_S = 60

RECIPE = Recipe(name="mf", task="lift").with_(
    train_steps=4, batch_size=8, width=16, depth=1, time_dim=8, time_hidden=8, cond_hidden=8, nfe=(1,)
)
#: the checkpoints on trial: a MeanFlow policy, and a Diffusion Policy one (DDPM on the temporal U-Net,
#: a diffusion sampler's schedule in its spec)
RECIPES = {
    "mf": RECIPE,
    "dp": RECIPE.with_(
        name="dp",
        objective="ddpm",
        options={"diffusion_steps": 8},
        architecture="unet",
        unet_dims=(8, 16),
        unet_groups=4,
        nfe=(2,),
        samplers=("ddim",),
    ),
}


class _Reached(Exception):
    """The command got past every check to its real work (stubbed out here)."""


class _Hang(Exception):
    pass


@contextlib.contextmanager
def _deadline(seconds: int):
    def expire(signum, frame):
        raise _Hang

    previous = signal.signal(signal.SIGALRM, expire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


class _Payload:
    def __reduce__(self):
        return (print, ("this pickle ran code",))


@pytest.fixture(scope="module", params=list(RECIPES))
def trained(request, tmp_path_factory):
    recipe = RECIPES[request.param]
    root = tmp_path_factory.mktemp(f"trial_{request.param}")
    write_robomimic(root / "lift.hdf5", lengths=(6, 5, 7))
    train_policy(recipe, load_dataset(recipe, root / "lift.hdf5"), root / "run", progress=False)
    result = root / "eval_nfe1.json"
    result.write_text(
        json.dumps(
            {
                "task": "lift",
                "nfe": 1,
                "episodes": 1,
                "seed": 0,
                "success_rate": 1.0,
                "success_ci95": [0.2, 1.0],
                "episode_success": [True],
            }
        )
    )
    return root, root / "run" / "checkpoint.pt", root / "lift.hdf5", result, recipe


def _mutants(checkpoint, data, tmp_path):
    """(kind, path): the fixed kinds of damaged or foreign files, then seeded random byte damage."""
    original = checkpoint.read_bytes()
    tmp_path.mkdir(parents=True, exist_ok=True)
    fixed = {
        "empty": b"",
        "text": b"step 100, loss 0.01\n",
        "hdf5": data.read_bytes(),
        "malicious pickle": pickle.dumps(_Payload()),
        "torch file of a list": None,
    }
    for kind, content in fixed.items():
        path = tmp_path / f"{kind.replace(' ', '_')}.pt"
        if content is None:
            torch.save([1, 2, 3], path)
        else:
            path.write_bytes(content)
        yield kind, path
    yield "folder", tmp_path
    yield "missing", tmp_path / "missing.pt"
    rng = random.Random(0)
    for i in range(RANDOM_MUTANTS):
        mutant = bytearray(original)
        kind = rng.choice(["truncated", "bytes overwritten", "bit flipped"])
        at = rng.randrange(len(mutant))
        if kind == "truncated":
            del mutant[at:]
        elif kind == "bytes overwritten":
            mutant[at : at + 64] = rng.randbytes(len(mutant[at : at + 64]))
        else:
            mutant[at] ^= 1 << rng.randrange(8)
        path = tmp_path / f"random_{i}.pt"
        path.write_bytes(bytes(mutant))
        yield kind, path


def _commands(root, data, result, recipe):
    """command name -> argv builder for a checkpoint path and a fresh output folder."""
    return {
        "dm1.eval": lambda ckpt, out: (
            dm1.eval.cli.main,
            ["--checkpoint", str(ckpt), "--out", str(out / "r.json"), "--quiet"],
        ),
        "dm1.deploy": lambda ckpt, out: (
            dm1.deploy.export.main,
            ["--checkpoint", str(ckpt), "--out", str(out / "p.pt2"), "--check", "0"],
        ),
        "dm1.zoo add": lambda ckpt, out: (
            zoo_main,
            [
                "--zoo",
                str(out / "zoo"),
                "add",
                "p",
                "--checkpoint",
                str(ckpt),
                "--command",
                "c",
                "--commit",
                "x",
                "--results",
                str(result),
            ],
        ),
        "recipe --resume": lambda ckpt, out: (
            lambda argv: dm1.recipe.main(recipe, argv),
            ["--resume", "--out", str(_run_folder(ckpt, out)), "--data", str(data), "--threads", "1"],
        ),
        "recipe --init-from": lambda ckpt, out: (
            lambda argv: dm1.recipe.main(recipe.with_(train_steps=1), argv),
            ["--init-from", str(ckpt), "--out", str(out / "run"), "--data", str(data), "--threads", "1"],
        ),
    }


def _run_folder(checkpoint, out):
    """A run folder whose ``checkpoint.pt`` is ``checkpoint`` (a symlink; missing stays missing)."""
    folder = out / "run"
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "checkpoint.pt").symlink_to(checkpoint.resolve())
    return folder


def _same_weights(path, reference) -> bool:
    try:
        loaded = load_policy(path).policy.state_dict()
    except CheckpointError:
        return False
    return all(torch.equal(value, reference[name]) for name, value in loaded.items())


def _outcome(main, argv, capsys) -> str:
    capsys.readouterr()
    try:
        with _deadline(DEADLINE_S):
            main(argv)
    except _Reached:
        return "accepted"
    except _Hang:
        return "hang"
    except SystemExit as stop:
        err = capsys.readouterr().err.strip().splitlines()
        if stop.code in (2, 3) and err and "Traceback" not in "\n".join(err) and "error" in err[-1]:
            return "clear error"
        return "accepted" if stop.code in (0, None) else f"exit {stop.code}: {err[-3:]}"
    except Exception as err:
        return f"traceback ({type(err).__name__}: {str(err)[:120]})"
    return "accepted"


def test_every_command_reports_every_damaged_checkpoint_in_one_line(trained, tmp_path, monkeypatch, capsys):
    root, checkpoint, data, result, recipe = trained
    reference = load_policy(checkpoint).policy.state_dict()

    def reached(*args, **kwargs):
        raise _Reached

    monkeypatch.setattr(dm1.eval.cli, "evaluate", reached)
    monkeypatch.setattr(dm1.deploy, "export_policy", reached)
    monkeypatch.setattr("dm1.recipe.runner.Trainer.run", reached)
    mutants = list(_mutants(checkpoint, data, tmp_path / "mutants"))
    counts = collections.defaultdict(collections.Counter)
    bad = []
    for command, build in _commands(root, data, result, recipe).items():
        for i, (kind, path) in enumerate(mutants):
            out = tmp_path / "out" / f"{command.replace(' ', '_')}_{i}"
            out.mkdir(parents=True)
            outcome = _outcome(*build(path, out), capsys)
            if outcome == "accepted":
                outcome = (
                    "harmless" if path.is_file() and _same_weights(path, reference) else "silently accepted"
                )
            counts[command][outcome] += 1
            if outcome not in ("clear error", "harmless"):
                bad.append((command, kind, path.name, outcome))
    for command, counter in counts.items():
        print(f"fault trial, {recipe.name} checkpoint, {command}: {dict(counter)}")
    assert not bad, bad
    assert all(counter["clear error"] >= len(mutants) // 2 for counter in counts.values())


def _logged_file(path):
    from dm1.rollout_log import EpisodeLogger

    with EpisodeLogger(path, cameras=("agentview",)) as log:
        for step in range(400):
            log.log_step(
                step,
                images={"agentview": np.full((8, 8, 3), step % 256, np.uint8)},
                poses={"robot0_eef": ([0.1, 0.0, step / 400], [0.0, 0.0, 0.0, 1.0])},
                plan=np.full((4, 7), step / 400.0),
                nfe=1,
                action=np.full(7, step / 400.0),
                reward=0.0,
                success=False,
            )


def _with_mcap_reader(path) -> list[tuple[str, int]]:
    """(topic, log time) of what the ``mcap`` package reads front to back, up to a break (which it
    reports as an ``McapError``, ``EndOfFile`` or, cut inside a record's header, ``struct.error``)."""
    import struct

    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader

    seen = []
    with path.open("rb") as stream:
        with contextlib.suppress(McapError, EOFError, ValueError, struct.error):
            for _, channel, message in NonSeekingReader(stream).iter_messages(log_time_order=False):
                seen.append((channel.topic, message.log_time))
    return seen


def _comparable(topics: dict) -> dict:
    """The messages of :func:`read_mcap` as plain values (protobuf objects as their bytes)."""
    return {
        topic: [(time, m.SerializeToString() if hasattr(m, "SerializeToString") else m) for time, m in items]
        for topic, items in topics.items()
    }


def test_damaged_mcap_logs_read_to_the_break_with_a_warning(tmp_path, capsys):
    from dm1.rollout_log import PartialMCAPWarning, read_mcap

    path = tmp_path / "episode.mcap"
    _logged_file(path)
    complete = _comparable(read_mcap(path))
    original = path.read_bytes()
    rng = random.Random(0)
    counts = collections.Counter()
    bad = []
    for i in range(MCAP_MUTANTS):
        mutant = bytearray(original)
        kind = rng.choice(["truncated", "bytes overwritten"])
        at = rng.randrange(len(mutant))
        if kind == "truncated":
            del mutant[at:]
        else:
            mutant[at : at + 16] = rng.randbytes(len(mutant[at : at + 16]))
        damaged = tmp_path / f"damaged_{i}.mcap"
        damaged.write_bytes(bytes(mutant))
        try:
            with _deadline(DEADLINE_S), warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                topics = _comparable(read_mcap(damaged))
        except _Hang:
            outcome = "hang"
        except Exception as err:
            outcome = f"traceback ({type(err).__name__}: {err})"
        else:
            warned = any(issubclass(w.category, PartialMCAPWarning) for w in caught)
            prefix = all(items == complete[topic][: len(items)] for topic, items in topics.items())
            if prefix and (warned or topics == complete):
                outcome = "clear error" if warned else "harmless"
            else:
                outcome = "silently accepted"
        if kind == "truncated" and outcome != "hang":
            streamed = _with_mcap_reader(damaged)
            logged = [(t, time) for t, items in complete.items() for time, _ in items]
            if not set(streamed) <= set(logged):
                outcome = "silently accepted"
        counts[outcome] += 1
        if outcome not in ("clear error", "harmless"):
            bad.append((kind, at, outcome))
    print(f"fault trial, MCAP logs: {dict(counts)}")
    assert not bad, bad


#: what a damaged LeRobotDataset folder file becomes (structural damage; see the test's docstring)
FOLDER_DAMAGE = {
    "deleted": None,
    "emptied": lambda data: b"",
    "truncated": lambda data: data[: len(data) // 2],
    "garbage": lambda data: random.Random(len(data)).randbytes(len(data)),
    "json of a list": lambda data: b"[1, 2, 3]",
}


@pytest.fixture(scope="module")
def lerobot_folder(tmp_path_factory):
    from dm1.data.lerobot_export import export_lerobot

    root = tmp_path_factory.mktemp("trial_lerobot")
    write_robomimic(root / "lift.hdf5", (5, 3, 4), image_keys=["agentview_image"], image_hw=(32, 32))
    export_lerobot(root / "lift.hdf5", root / "lift_lerobot")
    return root / "lift_lerobot"


def _folder_frames(folder, cameras=("agentview_image",)):
    """The training frames the folder gives (low-dim, actions and ``cameras``), or ``None`` if refused."""
    from dm1.data import DatasetError, RobomimicDataset

    try:
        return RobomimicDataset(folder, image_keys=list(cameras)).frames
    except DatasetError:
        return None


def _same_frames(frames, reference) -> bool:
    return frames.keys() == reference.keys() and all(
        torch.equal(frames[k], reference[k]) for k in reference.keys()
    )


def test_every_damaged_lerobot_folder_file_is_refused_in_one_line_or_harmless(
    lerobot_folder, tmp_path, monkeypatch, capsys
):
    """Each file of a LeRobotDataset folder (metadata JSON and parquet, data parquet, the camera video)
    deleted, emptied, cut in half, overwritten with noise or replaced by JSON of another type, then
    given to a recipe (``--data``, up to training) and to the dataset loader with the camera: each is a
    one-line error naming the folder's file, or harmless (the same training frames as the intact
    folder). Bit flips inside parquet pages or video frames are not tried: the format carries no
    checksums, so a flipped value reads as another value (``docs/data.md``)."""
    import shutil

    def reached(*args, **kwargs):
        raise _Reached

    monkeypatch.setattr("dm1.recipe.runner.Trainer.run", reached)
    reference, low_dim = _folder_frames(lerobot_folder), _folder_frames(lerobot_folder, ())
    files = sorted(p.relative_to(lerobot_folder) for p in lerobot_folder.rglob("*") if p.is_file())
    counts, bad = collections.Counter(), []
    for i, (name, damage) in enumerate((f, d) for f in files for d in FOLDER_DAMAGE):
        folder = shutil.copytree(lerobot_folder, tmp_path / f"folder_{i}")
        target = folder / name
        if FOLDER_DAMAGE[damage] is None:
            target.unlink()
        else:
            target.write_bytes(FOLDER_DAMAGE[damage](target.read_bytes()))
        argv = ["--data", str(folder), "--out", str(tmp_path / f"run_{i}"), "--threads", "1"]
        outcomes = [_outcome(lambda a: dm1.recipe.main(RECIPE, a), argv, capsys)]
        if outcomes[0] == "accepted":  # the low-dim recipe trains on these frames: the intact folder's?
            frames = _folder_frames(folder, ())
            outcomes[0] = (
                "harmless" if frames is not None and _same_frames(frames, low_dim) else "silently accepted"
            )
        try:
            with _deadline(DEADLINE_S):
                frames = _folder_frames(folder)
            outcomes.append(
                "clear error"
                if frames is None
                else "harmless"
                if _same_frames(frames, reference)
                else "silently accepted"
            )
        except _Hang:
            outcomes.append("hang")
        except Exception as err:  # anything but a DatasetError is what the trial looks for
            outcomes.append(f"traceback ({type(err).__name__}: {str(err)[:120]})")
        for command, outcome in zip(("recipe --data", "loader"), outcomes, strict=True):
            counts[(command, outcome)] += 1
            if outcome not in ("clear error", "harmless"):
                bad.append((command, str(name), damage, outcome))
    print(f"fault trial, LeRobot folder files: {dict(counts)}")
    assert not bad, bad
