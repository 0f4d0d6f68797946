"""Reads that the HDF5 library can hang on, run with a deadline in a child process.

A variable-length string attribute (robomimic's ``data.attrs["env_args"]``) lives in the file's global
heap; when the bytes there are damaged (a file whose tail was zeroed or overwritten), libhdf5 can spin
forever inside the read, holding h5py's lock, so no thread can interrupt it. The read therefore runs in a
forked child that is killed at the deadline; the caller gets the value or a clear error, never a hang.
"""

from __future__ import annotations

import multiprocessing
from pathlib import Path

__all__ = ["ATTRIBUTE_DEADLINE_S", "ReadTimeout", "read_attribute"]

#: seconds a single attribute read may take (a healthy one takes milliseconds)
ATTRIBUTE_DEADLINE_S = 20.0


class ReadTimeout(OSError):
    """An HDF5 read did not finish before its deadline, or its child process died."""


def _read_in_child(path: str, group: str, name: str, conn) -> None:
    import h5py

    try:
        with h5py.File(path, "r") as file:
            value = file[group].attrs.get(name)
        conn.send(("ok", value.decode() if isinstance(value, bytes) else value))
    except BaseException as err:  # sent back and raised in the parent
        conn.send(("error", f"{type(err).__name__}: {err}"))
    finally:
        conn.close()


def read_attribute(path: Path, group: str, name: str, deadline_s: float | None = None) -> object:
    """``file[group].attrs.get(name)`` (bytes decoded to ``str``), read in a forked child.

    Raises:
        ReadTimeout: the read took longer than ``deadline_s`` (default :data:`ATTRIBUTE_DEADLINE_S`) or
            the child died; :class:`OSError` with the child's error message when h5py raised.
    """
    deadline_s = ATTRIBUTE_DEADLINE_S if deadline_s is None else deadline_s
    context = multiprocessing.get_context("fork")
    parent, child = context.Pipe(duplex=False)
    process = context.Process(target=_read_in_child, args=(str(path), group, name, child), daemon=True)
    process.start()
    child.close()
    try:
        if not parent.poll(deadline_s):
            raise ReadTimeout(
                f"reading {group}.attrs[{name!r}] did not finish in {deadline_s:.0f} s (damaged HDF5 metadata, "
                "e.g. a zeroed or overwritten end of the file)"
            )
        try:
            status, value = parent.recv()
        except EOFError:
            raise ReadTimeout(f"the process reading {group}.attrs[{name!r}] died") from None
    finally:
        if process.is_alive():
            process.kill()
        process.join()
        parent.close()
    if status == "error":
        raise OSError(value)
    return value
