"""Faults become one line and an exit status (dm1.cli.errors), and nothing good is lost on the way.

A full disk is made real with ``RLIMIT_FSIZE`` in a child process (``SIGXFSZ`` ignored, so a write past
the limit fails as a full disk's does, with torch's own ``unexpected pos`` error)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from dm1.cli.errors import TERMINATED, USER_ERROR
from tiny_recipe import TINY

ROOT = Path(__file__).resolve().parents[1]


def _run_with_file_size_limit(limit_bytes: int, code: str) -> subprocess.CompletedProcess:
    prologue = textwrap.dedent(
        f"""
        import resource, signal, sys
        sys.path.insert(0, {str(ROOT / "tests")!r})
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, ({limit_bytes}, {limit_bytes}))
        """
    )
    env = os.environ | {"OMP_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, "-c", prologue + textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        cwd=ROOT,
    )


def test_a_refused_checkpoint_write_keeps_the_last_good_checkpoint(tmp_path):
    path = tmp_path / "checkpoint.pt"
    done = _run_with_file_size_limit(
        100_000,
        f"""
        import torch
        from dm1.train import CheckpointWriteError, save_checkpoint
        save_checkpoint({{"weights": torch.zeros(10)}}, {str(path)!r})
        try:
            save_checkpoint({{"weights": torch.zeros(100_000)}}, {str(path)!r})
        except CheckpointWriteError as err:
            print(err)
        """,
    )
    assert done.returncode == 0, done.stderr
    message = done.stdout.strip()
    assert "the file system refused the checkpoint (a full disk?" in message
    assert message.endswith(f"the last good checkpoint {path} is unchanged")
    from dm1.train import load_checkpoint

    assert load_checkpoint(path)["weights"].shape == (10,)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.pt"]


def test_a_full_disk_during_training_is_one_line_and_exit_2(tmp_path):
    from dm1.recipe import demonstrations

    data = demonstrations(TINY, tmp_path / "data")
    out = tmp_path / "run"
    done = _run_with_file_size_limit(
        60_000,  # the logs fit, the tiny net's ~150 kB checkpoint does not
        f"""
        import dm1.recipe
        from tiny_recipe import TINY
        dm1.recipe.main(TINY, ["--data", {str(data)!r}, "--out", {str(out)!r}, "--threads", "1"])
        """,
    )
    lines = done.stderr.strip().splitlines()
    assert done.returncode == USER_ERROR, done.stderr
    assert lines[-1].startswith("mf_disp: error: ") and "a full disk?" in lines[-1], lines
    assert "no checkpoint was written" in lines[-1] and "Traceback" not in done.stderr
    assert not list(out.glob("*.tmp")) and not list(out.glob(".*.tmp"))


def test_the_heartbeat_timeout_is_a_flag_of_dm1_eval_and_of_the_recipes(tmp_path, monkeypatch, capsys):
    import dm1.eval.cli
    from dm1.eval import LoadedPolicy
    from dm1.nn import PolicySpec
    from dm1.recipe import configure
    from dm1.recipe.resume import RESUMABLE_CHANGES

    seen = {}

    def evaluate(policy, setup, **kwargs):
        seen["setup"] = setup
        raise SystemExit(0)

    loaded = LoadedPolicy(None, PolicySpec(4, 7, 19, task="lift", method="mf"))
    monkeypatch.setattr(dm1.eval.cli, "load_policy", lambda path: loaded)
    monkeypatch.setattr(dm1.eval.cli, "evaluate", evaluate)
    argv = ["--checkpoint", "c.pt", "--out", str(tmp_path / "r.json"), "--heartbeat-timeout", "7.5"]
    with pytest.raises(SystemExit):
        dm1.eval.cli.main(argv)
    assert seen["setup"].heartbeat_timeout_s == 7.5
    with pytest.raises(SystemExit) as stop:
        dm1.eval.cli.main([*argv[:-1], "0"])
    assert (
        stop.value.code == 2
        and "--heartbeat-timeout: must be finite and > 0 seconds, got 0.0" in capsys.readouterr().err
    )
    recipe, _ = configure(TINY, ["--heartbeat-timeout", "30"])
    assert recipe.evaluation.heartbeat_timeout_s == 30 and "heartbeat_timeout_s" in RESUMABLE_CHANGES


def test_sweep_refuses_an_unwritable_out_before_any_run(tmp_path, monkeypatch, capsys):
    import dm1.recipe.sweep

    monkeypatch.setattr(dm1.recipe.sweep, "run_or_collect", lambda *a, **k: pytest.fail("a run started"))
    (tmp_path / "file").write_text("not a folder")
    with pytest.raises(SystemExit) as stop:
        dm1.recipe.sweep.main(
            ["--tasks", "lift", "--recipes", "mf", "--out", str(tmp_path / "file" / "sweep")]
        )
    err = capsys.readouterr().err
    assert stop.value.code == USER_ERROR and err.startswith("dm1-sweep: error: ")
    assert "file/sweep: cannot write the sweep's runs and summary there" in err and len(err.splitlines()) == 1


@pytest.mark.parametrize(
    ("out", "extra", "message"),
    [
        ("folder", [], "is a folder; give the .hdf5 file"),
        ("existing.hdf5", [], "exists; give --overwrite to replace it"),
        ("file/demos.hdf5", ["--overwrite"], "cannot write the --out demonstrations there"),
    ],
)
def test_experts_refuse_an_out_they_cannot_or_should_not_write_before_collecting(
    tmp_path, monkeypatch, capsys, out, extra, message
):
    import dm1.experts.__main__ as experts_cli

    monkeypatch.setattr(experts_cli, "collect", lambda *a, **k: pytest.fail("a collection started"))
    (tmp_path / "folder").mkdir()
    (tmp_path / "existing.hdf5").write_bytes(b"kept")
    (tmp_path / "file").write_text("not a folder")
    with pytest.raises(SystemExit) as stop:
        experts_cli.main(["--task", "lift", "--episodes", "1", "--out", str(tmp_path / out), *extra])
    err = capsys.readouterr().err
    assert stop.value.code == USER_ERROR and message in err.splitlines()[-1]
    assert (tmp_path / "existing.hdf5").read_bytes() == b"kept"


def test_a_file_that_is_not_a_result_is_named(tmp_path):
    from dm1.eval import ResultFileError, read_result

    for name, text, message in (
        ("log.json", "success 9/10", "not JSON"),
        ("other.json", json.dumps({"task": "lift"}), "no success_rate"),
        ("list.json", "[0.5]", "no success_rate"),
    ):
        (tmp_path / name).write_text(text)
        with pytest.raises(ResultFileError, match=f"{name}: not a dm1 evaluation result.*{message}"):
            read_result(tmp_path / name)


def test_eval_refuses_act_steps_beyond_the_chunk_before_building_envs(tmp_path, monkeypatch, capsys):
    import dm1.eval.cli

    monkeypatch.setattr(dm1.eval.cli, "evaluate", lambda *a, **k: pytest.fail("the evaluation started"))
    checkpoint = ROOT / "zoo" / "square_mf.pt"
    with pytest.raises(SystemExit) as stop:
        dm1.eval.cli.main(
            ["--checkpoint", str(checkpoint), "--act-steps", "9", "--out", str(tmp_path / "r.json")]
        )
    err = capsys.readouterr().err
    assert stop.value.code == USER_ERROR
    assert "--act-steps 9: the policy plans chunks of 4 actions" in err.splitlines()[-1]


def test_a_recipe_refuses_a_data_dir_it_cannot_write_before_collecting(tmp_path, monkeypatch, capsys):
    import dm1.experts
    import dm1.recipe

    monkeypatch.setattr(dm1.experts, "collect", lambda *a, **k: pytest.fail("a collection started"))
    (tmp_path / "file").write_text("not a folder")
    argv = ["--data-dir", str(tmp_path / "file"), "--out", str(tmp_path / "run")]
    with pytest.raises(SystemExit) as stop:
        dm1.recipe.main(TINY, argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert stop.value.code == USER_ERROR
    assert (
        err[-1]
        == f"mf_disp: error: {tmp_path / 'file'}: cannot write the demonstrations (--data-dir) there (File exists)"
    )


def test_export_and_zoo_refuse_an_unwritable_out_before_loading(tmp_path, monkeypatch, capsys):
    import dm1.deploy.export
    from dm1.zoo.__main__ import main as zoo_main

    monkeypatch.setattr(dm1.deploy, "export_policy", lambda *a, **k: pytest.fail("the export started"))
    (tmp_path / "file").write_text("not a folder")
    checkpoint = str(ROOT / "zoo" / "square_mf.pt")
    for command, prog in (
        (
            lambda: dm1.deploy.export.main(
                ["--checkpoint", checkpoint, "--out", str(tmp_path / "file" / "p.pt2")]
            ),
            "dm1-export",
        ),
        (
            lambda: zoo_main(
                [
                    "--zoo",
                    str(tmp_path / "file"),
                    "add",
                    "p",
                    "--checkpoint",
                    checkpoint,
                    "--command",
                    "c",
                    "--commit",
                    "x",
                    "--results",
                    "r.json",
                ]
            ),
            "dm1-zoo",
        ),
    ):
        with pytest.raises(SystemExit) as stop:
            command()
        err = capsys.readouterr().err.strip().splitlines()
        assert (
            stop.value.code == USER_ERROR
            and err[-1].startswith(f"{prog}: error: ")
            and "cannot write" in err[-1]
        )


def _children(pid: int) -> set[int]:
    """The live processes whose parent is ``pid`` (from /proc)."""
    found = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:  # the process ended while we looked
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            found.add(int(stat.parent.name))
    return found


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads the process table from /proc")
def test_a_sigterm_while_workers_collect_stops_them_and_leaves_no_partial_file(tmp_path):
    """A recipe stopped by ``kill`` (SIGTERM) while its 2 demonstration workers run exits 143, its
    workers end with it, and the data folder holds no temporary file (nothing half-written)."""
    data = tmp_path / "data"
    code = textwrap.dedent(
        f"""
        import sys
        sys.path.insert(0, {str(ROOT / "tests")!r})
        from tiny_recipe import TINY
        from dm1.recipe import main
        main(TINY.with_(demos=40), ["--out", {str(tmp_path / "run")!r}, "--data-dir", {str(data)!r}])
        """
    )
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    recipe = subprocess.Popen([sys.executable, "-c", code], stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.monotonic() + 240
    workers: set[int] = set()
    while len(workers) < 2 and time.monotonic() < deadline and recipe.poll() is None:
        workers = {
            pid for pid in _children(recipe.pid) if "spawn_main" in Path(f"/proc/{pid}/cmdline").read_text()
        }
        time.sleep(0.2)
    assert len(workers) == 2, "the recipe never started its 2 demonstration workers"
    time.sleep(3)  # collecting: the atomic writer's temporary file exists
    assert list(data.glob(".*.tmp")), "no collection under way to stop"
    recipe.send_signal(signal.SIGTERM)
    assert recipe.wait(timeout=60) == TERMINATED, recipe.stderr.read()
    stop = time.monotonic() + 30
    while any(map(_alive, workers)) and time.monotonic() < stop:
        time.sleep(0.2)
    assert not any(map(_alive, workers)), "demonstration workers outlived the recipe"
    assert list(data.iterdir()) == []


def test_a_non_finite_loss_is_one_line_and_exit_4(capsys):
    from dm1.cli.errors import TRAINING_FAILED, one_line_errors
    from dm1.train import NonFiniteLossError

    with pytest.raises(SystemExit) as stop, one_line_errors("dm1-train"):
        raise NonFiniteLossError("step 3: loss term 'loss_meanflow' is nan")
    assert stop.value.code == TRAINING_FAILED == 4
    assert capsys.readouterr().err == (
        "dm1-train: training failed: step 3: loss term 'loss_meanflow' is nan (the last checkpoint is kept)\n"
    )
