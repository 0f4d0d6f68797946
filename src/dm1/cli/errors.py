"""One place that turns the faults dm1 detects into one line on stderr and an exit status, for every
command (``python -m dm1.eval``, ``dm1.deploy``, ``dm1.recipe.run_preset``, ``dm1.recipe.sweep``, ``dm1.experts``, ``dm1.zoo``,
the recipes).

Exit statuses: :data:`USER_ERROR` (2, as argparse uses for a bad flag) for a bad or foreign file, a
mismatched checkpoint, a missing or unwritable path, an output another command is writing; :data:`EVALUATION_FAILED` (3) for an evaluation that
could not finish (a worker died or hung, the policy returned non-finite actions); :data:`TRAINING_FAILED`
(4) for a training or fine-tuning run stopped by a non-finite loss (its last checkpoint is kept). Anything else is a bug
and keeps its traceback. A command that only checks (``python -m dm1.zoo check``) exits 1 when the check
finds problems.

A SIGTERM (``kill``, a scheduler stopping the job) ends a command as Ctrl-C does: its ``with`` blocks
unwind, so temporary files are removed and worker processes stopped, and it exits with
:data:`TERMINATED` (143, the shell's status for a SIGTERM).
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["EVALUATION_FAILED", "TERMINATED", "TRAINING_FAILED", "USER_ERROR", "one_line_errors"]

USER_ERROR = 2
EVALUATION_FAILED = 3
TRAINING_FAILED = 4
TERMINATED = 128 + signal.SIGTERM


def _user_errors() -> tuple[type[BaseException], ...]:
    from dm1.data.errors import DatasetError
    from dm1.eval.results import ResultFileError
    from dm1.recipe.resume import RecipeError
    from dm1.train.checkpoint import CheckpointError
    from dm1.utils.atomic import UnwritableError
    from dm1.utils.memory_budget import MemoryBudgetError
    from dm1.utils.output_lock import OutputInUseError
    from dm1.zoo import ZooError

    # OSError: a missing, existing or unreadable path, a full disk (the file systems' own one-line messages)
    return (
        CheckpointError,
        DatasetError,
        MemoryBudgetError,
        OutputInUseError,
        RecipeError,
        ResultFileError,
        UnwritableError,
        ZooError,
        OSError,
    )


def _evaluation_failures() -> tuple[type[BaseException], ...]:
    from dm1.eval.finite import NonFiniteActionError
    from dm1.eval.remote import PolicyServerError
    from dm1.eval.sharding import ShardedEvaluationError
    from dm1.eval.workers import EvaluationWorkerError

    return (EvaluationWorkerError, NonFiniteActionError, PolicyServerError, ShardedEvaluationError)


def _training_failures() -> tuple[type[BaseException], ...]:
    from dm1.train.trainer import NonFiniteLossError

    return (NonFiniteLossError,)


def _one_line(err: BaseException) -> str:
    """The message's first line, plus its last when it carries a worker's traceback."""
    lines = [line for line in str(err).splitlines() if line.strip()] or [type(err).__name__]
    return lines[0] if len(lines) == 1 else f"{lines[0]} ... {lines[-1].strip()}"


def _exit_on_sigterm(signum: int, frame) -> None:
    raise SystemExit(TERMINATED)


@contextmanager
def one_line_errors(prog: str) -> Iterator[None]:
    """Run a command's body; a detected fault becomes ``<prog>: error: <message>`` and its exit status,
    and a SIGTERM a :class:`SystemExit` (:data:`TERMINATED`) raised where the body is (main thread only;
    the previous handler is restored after)."""
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _exit_on_sigterm) if main_thread else None
    try:
        yield
    except _user_errors() as err:
        print(f"{prog}: error: {_one_line(err)}", file=sys.stderr)
        raise SystemExit(USER_ERROR) from None
    except _evaluation_failures() as err:
        print(f"{prog}: evaluation failed: {_one_line(err)}", file=sys.stderr)
        raise SystemExit(EVALUATION_FAILED) from None
    except _training_failures() as err:
        print(f"{prog}: training failed: {_one_line(err)} (the last checkpoint is kept)", file=sys.stderr)
        raise SystemExit(TRAINING_FAILED) from None
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)
