"""One writer per output: an exclusive lock that a command holds on the output it writes.

A command that writes an output (a recipe's run folder, ``dm1-collect``'s dataset, ``dm1-eval --out``'s
JSON, the zoo folder, a fine-tuning run) holds :func:`lock_output` on it for as long as it writes. The
lock is the file ``.<name>.lock`` beside the output (in its parent folder, so that an output written by
renaming a temporary into place can be locked before it exists), held with ``fcntl.flock``: advisory,
and released by the kernel when the holder ends, however it ends. Its text names the holder (process
id and command line).

- A second command on the same output fails at once with :class:`OutputInUseError`, one line naming
  the holder; it has written nothing.
- A lock file left by a holder that is gone (killed with SIGKILL, so it could not remove the file) is
  taken over, and one line on stderr says so.
- The holder removes the lock file when it releases it.

Two processes of one ``torchrun`` job write one output from rank 0: only rank 0 takes the lock.
"""

from __future__ import annotations

import fcntl
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from dm1.utils.atomic import UnwritableError

__all__ = ["OutputInUseError", "lock_output", "lock_path"]

_ATTEMPTS = 5  # a holder that releases while we open its file makes us retry on the new file


class OutputInUseError(RuntimeError):
    """Another process holds the lock of the output this command would write."""


def lock_path(output: str | os.PathLike) -> Path:
    """The lock file of ``output``: ``.<name>.lock`` in its parent folder."""
    output = Path(output)
    return output.parent / f".{output.name}.lock"


def _holder_text() -> str:
    return f"{os.getpid()} {' '.join([Path(sys.executable).name, *sys.argv])}\n"


def _describe(text: str) -> str:
    pid, _, command = text.strip().partition(" ")
    return f"process {pid} ({command})" if pid else "another process"


def _open_locked(path: Path, what: str, output: Path) -> int:
    """A descriptor of ``path`` that this process holds the exclusive lock of."""
    for _ in range(_ATTEMPTS):
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 4096).decode(errors="replace")
            os.close(fd)
            raise OutputInUseError(
                f"{output}: {_describe(holder)} is writing this {what} (lock {path}); wait for it, "
                "or choose another output"
            ) from None
        try:  # the previous holder may have removed the file between our open and our lock
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return fd
        os.close(fd)
    raise OutputInUseError(f"{output}: its lock {path} keeps changing hands; another command is writing it")


@contextmanager
def lock_output(output: str | os.PathLike, what: str = "output", *, enabled: bool = True) -> Iterator[Path]:
    """Hold the exclusive lock of ``output`` (a file or folder, which need not exist yet) for the block.

    Args:
        output: what the command writes.
        what: its name in the messages ("run", "dataset", "evaluation", ...).
        enabled: ``False`` takes no lock (a rank other than 0 of a distributed job).

    Yields:
        the lock file's path.

    Raises:
        OutputInUseError: another live process holds the lock; nothing was written.
        UnwritableError: the lock cannot be made beside ``output`` (its folder cannot be written).
    """
    output = Path(output)
    path = lock_path(output)
    if not enabled:
        yield path
        return
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = _open_locked(path, what, output)
    except OSError as err:
        raise UnwritableError(f"{output}: cannot write the {what} there ({err.strerror or err})") from None
    try:
        stale = os.pread(fd, 4096, 0).decode(errors="replace")
        if stale.strip():
            print(f"dm1: taking over the lock {path} of {_describe(stale)}, which is gone", file=sys.stderr)
        os.ftruncate(fd, 0)
        os.pwrite(fd, _holder_text().encode(), 0)
        yield path
    finally:
        try:  # removed while still locked, so a process that opened the old file sees it go and retries
            if os.stat(path).st_ino == os.fstat(fd).st_ino:
                os.unlink(path)
        except FileNotFoundError:
            pass
        os.close(fd)
