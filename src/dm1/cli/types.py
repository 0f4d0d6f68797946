"""argparse types shared by dm1's command lines: bad values fail in the parser (exit 2, usage message)
before any demonstration, training or evaluation work starts."""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Iterator
from contextlib import contextmanager

from dm1.tasks import get_task

__all__ = [
    "at_least",
    "available_cores",
    "default_device",
    "default_threads",
    "device_name",
    "positive_seconds",
    "shard_spec",
    "task_name",
    "torch_threads",
    "weight",
]


def default_device() -> str:
    """``"cuda"`` when a CUDA device is available, else ``"cpu"`` (the recipes' ``--device`` default)."""
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


def available_cores() -> int:
    """The CPU cores this process may run on (its affinity mask; ``os.cpu_count()`` where there is none)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # macOS, Windows
        return os.cpu_count() or 1


def default_threads() -> int:
    """Training's torch intra-op threads when ``--threads`` is not given: ``OMP_NUM_THREADS`` when it is
    set to a positive integer (``torchrun`` sets 1 per rank), else every core this process may run on.
    One process with both threads of a 2-core machine trains 1.5x faster than with one, and faster than
    two DDP processes of one thread each (``docs/scale.md``)."""
    text = os.environ.get("OMP_NUM_THREADS", "").strip()
    if text.isdigit() and int(text) > 0:
        return int(text)
    return available_cores()


@contextmanager
def torch_threads(threads: int) -> Iterator[None]:
    """Run the block with ``torch.set_num_threads(threads)``, then restore the previous count."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def device_name(text: str) -> str:
    """argparse type: a torch device string that exists on this machine (``cpu``, ``cuda``, ``cuda:1``)."""
    import torch

    try:
        device = torch.device(text)
    except RuntimeError:
        raise argparse.ArgumentTypeError(f"not a torch device: {text!r} (e.g. cpu, cuda, cuda:0)") from None
    if device.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            raise argparse.ArgumentTypeError(f"{text}: torch.cuda.is_available() is False on this machine")
        if device.index is not None and device.index >= count:
            raise argparse.ArgumentTypeError(f"{text}: this machine has {count} CUDA device(s)")
    elif device.type != "cpu":
        raise argparse.ArgumentTypeError(f"device type {device.type!r} is not supported: use cpu or cuda")
    return text


def at_least(low: int):
    """argparse type: an integer >= ``low``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be >= {low}, got {value}")
        return value

    parse.__name__ = f"integer >= {low}"
    return parse


def weight(text: str) -> float:
    """argparse type: a finite weight >= 0 (a dispersion weight)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"must be finite and >= 0, got {text}")
    return value


def positive_seconds(text: str) -> float:
    """argparse type: a finite duration > 0 seconds (a timeout)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be finite and > 0 seconds, got {text}")
    return value


def shard_spec(text: str) -> tuple[int, int]:
    """argparse type: ``K/N`` (``0 <= K < N``), this process's share of runs split among N processes."""
    try:
        shard, shards = (int(x) for x in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected K/N, e.g. 0/2, got {text!r}") from None
    if not 0 <= shard < shards:
        raise argparse.ArgumentTypeError(f"K/N needs 0 <= K < N, got {text}")
    return shard, shards


def task_name(text: str) -> str:
    """argparse type: a task name, with the closest valid name suggested otherwise."""
    try:
        get_task(text)
    except KeyError as err:
        raise argparse.ArgumentTypeError(err.args[0]) from None
    return text


def memory_size(text: str) -> int:
    """argparse type: a memory size in bytes, ``8G``, ``512M``... (:func:`~dm1.utils.memory_budget.parse_size`)."""
    from dm1.utils.memory_budget import parse_size

    try:
        return parse_size(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


class _SetMemoryBudget(argparse.Action):
    """Sets the process's memory budget when the flag is parsed (and its child processes', through the
    environment), so a command needs nothing more than the flag."""

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        from dm1.utils.memory_budget import set_memory_budget

        set_memory_budget(values)
        setattr(namespace, self.dest, values)


def add_memory_budget_flag(parser: argparse.ArgumentParser) -> None:
    """``--memory-budget SIZE``: the most a file may make the command read (:mod:`dm1.utils.memory_budget`),
    applied as it is parsed."""
    from dm1.utils.memory_budget import ENV_VAR, memory_budget

    parser.add_argument(
        "--memory-budget",
        type=memory_size,
        action=_SetMemoryBudget,
        default=None,
        metavar="SIZE",
        help=f"the most data a file may declare before it is refused, e.g. 8G (default: {ENV_VAR} if set, else "
        f"half this machine's memory: here {memory_budget() / 2**30:.1f} GiB)",
    )
