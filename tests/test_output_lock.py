"""One writer per output (dm1.utils.output_lock): a second command on an output that another process is
writing fails at once, naming that process, and writes nothing; a lock left by a killed process is taken
over, said in one line; every command that writes an output takes the lock."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from dm1.cli.errors import USER_ERROR
from dm1.utils.output_lock import OutputInUseError, lock_output, lock_path
from tiny_recipe import TINY

ROOT = Path(__file__).resolve().parents[1]


class _Holder:
    """A separate process that holds the lock of ``output`` until it is stopped."""

    def __init__(self, output: Path):
        code = textwrap.dedent(
            f"""
            import sys, time
            from dm1.cli.errors import one_line_errors
            from dm1.utils.output_lock import lock_output
            with one_line_errors("holder"), lock_output({str(output)!r}, "run"):  # SIGTERM unwinds, as in a command
                print("held", flush=True)
                time.sleep(120)
            """
        )
        self.process = subprocess.Popen(
            [sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, cwd=ROOT
        )
        assert self.process.stdout.readline().strip() == "held"

    def stop(self, sig: int = signal.SIGTERM) -> None:
        self.process.send_signal(sig)
        # generous: its exit (interpreter teardown) took over 30 s once beside two evaluations' workers
        self.process.wait(timeout=180)

    def __enter__(self) -> _Holder:
        return self

    def __exit__(self, *exc) -> None:
        if self.process.poll() is None:
            self.stop(signal.SIGKILL)


def test_a_second_writer_is_refused_naming_the_holder_and_gets_the_lock_once_it_is_released(tmp_path):
    output = tmp_path / "run"
    with _Holder(output) as holder:
        with pytest.raises(OutputInUseError) as refused:
            with lock_output(output, "run"):
                pytest.fail("two processes held one lock")
        message = str(refused.value)
        assert message.startswith(f"{output}: process {holder.process.pid} (")
        assert "is writing this run" in message and str(lock_path(output)) in message
        holder.stop()
    assert not lock_path(output).exists()  # the holder removed its lock file on the way out
    with lock_output(output, "run") as path:
        assert path.read_text().split()[0] == str(os.getpid())
    assert not path.exists() and not output.exists()  # the lock creates nothing but its own file


def test_a_lock_left_by_a_killed_process_is_taken_over_in_one_line(tmp_path, capsys):
    output = tmp_path / "data.hdf5"
    with _Holder(output) as holder:
        holder.stop(signal.SIGKILL)  # no cleanup: its lock file stays, unlocked
    assert lock_path(output).read_text().split()[0] == str(holder.process.pid)
    with lock_output(output, "dataset"):
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1, err
        assert err[0].startswith(
            f"dm1: taking over the lock {lock_path(output)} of process {holder.process.pid} ("
        )
        assert err[0].endswith(", which is gone")
    assert not lock_path(output).exists()


def test_a_lock_in_the_same_process_is_refused_too_and_a_disabled_lock_takes_nothing(tmp_path):
    output = tmp_path / "run"
    with lock_output(output, "run"):
        with pytest.raises(OutputInUseError):
            with lock_output(output, "run"):
                pass
        with lock_output(output, "run", enabled=False):  # a rank other than 0
            pass
        assert lock_path(output).exists()


def _zoo_add(tmp_path: Path, zoo: Path) -> list[str]:
    checkpoint = str(ROOT / "zoo" / "square_mf.pt")
    return ["--zoo", str(zoo), "add", "p", "--checkpoint", checkpoint, "--command", "c", "--commit", "x",
            "--results", str(tmp_path / "r.json")]  # fmt: skip


@pytest.mark.parametrize("command", ["recipe", "dm1-collect", "dm1-eval", "dm1-zoo", "fine-tuning"])
def test_every_writing_command_refuses_an_output_in_use_before_any_work(
    tmp_path, monkeypatch, capsys, command
):
    import dm1.eval.cli
    import dm1.experts.__main__ as experts_cli
    import dm1.recipe
    from dm1.finetune import FinetuneConfig
    from dm1.finetune.cli import main as finetune_main
    from dm1.zoo.__main__ import main as zoo_main

    def no_work(*args, **kwargs):
        pytest.fail("the command started its work")

    monkeypatch.setattr(dm1.recipe.runner, "demonstrations", no_work)
    monkeypatch.setattr(experts_cli, "collect", no_work)
    monkeypatch.setattr(dm1.eval.cli, "evaluate", no_work)
    monkeypatch.setattr("dm1.train.save_policy_checkpoint", no_work)
    monkeypatch.setattr("dm1.finetune.cli.Finetuner", no_work)
    monkeypatch.setattr("dm1.zoo._result_entry", lambda path, task: {"nfe": 1})
    output = tmp_path / {"dm1-collect": "d.hdf5", "dm1-eval": "r.json", "dm1-zoo": "zoo"}.get(command, "run")
    checkpoint = str(ROOT / "zoo" / "square_mf.pt")
    run = {
        "recipe": lambda: dm1.recipe.main(TINY, ["--out", str(output), "--data-dir", str(tmp_path / "data")]),
        "dm1-collect": lambda: experts_cli.main(["--task", "lift", "--episodes", "1", "--out", str(output)]),
        "dm1-eval": lambda: dm1.eval.cli.main(
            ["--checkpoint", checkpoint, "--episodes", "1", "--out", str(output)]
        ),
        "dm1-zoo": lambda: zoo_main(_zoo_add(tmp_path, output)),
        "fine-tuning": lambda: finetune_main(
            FinetuneConfig(name="ft", init=checkpoint), ["--out", str(output)]
        ),
    }[command]
    with _Holder(output) as holder:
        with pytest.raises(SystemExit) as stop:
            run()
    err = capsys.readouterr().err.strip().splitlines()
    assert stop.value.code == USER_ERROR
    assert f"process {holder.process.pid} (" in err[-1] and "is writing this" in err[-1], err
    assert not output.exists() or not any(
        output.iterdir()
    )  # nothing written (dm1-zoo probes its folder first)
