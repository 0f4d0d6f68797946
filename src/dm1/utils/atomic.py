"""Atomic file writes: a temporary file in the destination's folder, renamed into place on success.

``os.replace`` is atomic on POSIX, so a reader sees either the previous file or the complete new one,
never a partial write; on an exception (``KeyboardInterrupt`` included) the temporary file is removed.
The result gets the permissions a plain ``open(path, "w")`` would give (``tempfile`` makes ``0600``).

A process killed inside the block (``kill -9``: no ``finally``) leaves its temporary file behind. The
temporary's name carries the writer's process id, ``.<name>.<pid>.<random>.tmp``, and the next write
to the same ``path`` removes the temporaries of writers that no longer run (one machine: process ids
are checked with ``os.kill(pid, 0)``); a live writer's temporary is left alone.
"""

from __future__ import annotations

import glob
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["UnwritableError", "atomic_path", "check_writable", "remove_stale_temporaries"]


class UnwritableError(ValueError):
    """A folder where a command must write its outputs cannot be created or written."""


def check_writable(folder: str | os.PathLike, what: str = "outputs") -> Path:
    """Create ``folder`` and write (then remove) a probe file in it, so that a command fails before its
    work rather than after it; :class:`UnwritableError` naming the folder otherwise."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as err:
        raise UnwritableError(f"{folder}: cannot write the {what} there ({err.strerror or err})") from None
    return folder


def _default_mode() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


def remove_stale_temporaries(path: str | os.PathLike) -> list[Path]:
    """Remove the temporaries :func:`atomic_path` left next to ``path`` in processes that no longer run
    (killed mid-write); returns what was removed."""
    path = Path(path)
    removed = []
    for tmp in path.parent.glob(f".{glob.escape(path.name)}.*.tmp"):
        pid = tmp.name[len(path.name) + 2 :].split(".", 1)[0]
        if pid.isdigit() and int(pid) != os.getpid() and not _running(int(pid)):
            tmp.unlink(missing_ok=True)
            removed.append(tmp)
    return removed


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; write it inside the block, and it replaces ``path``.

    Examples:
        >>> import json, tempfile, pathlib
        >>> target = pathlib.Path(tempfile.mkdtemp()) / "result.json"
        >>> with atomic_path(target) as tmp:
        ...     _ = tmp.write_text(json.dumps({"ok": True}))
        >>> json.loads(target.read_text())
        {'ok': True}
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(path)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp")
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, _default_mode())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
