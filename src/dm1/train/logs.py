"""Training logs under a run folder: ``train_log.csv`` always, TensorBoard events when installed.

Both take the rows :class:`~dm1.train.Trainer` produces (``{"step": int, "lr": float, "steps_per_s": float,
"train_s": float, "loss_*": float, ...}``; ``train_s`` is the training wall time since step 0, over every
resumed segment, and ``steps_per_s`` the mean rate since the segment began). Both open at the step training starts from and drop what an earlier run logged
after it, so that a resumed run's logs hold each step once (the rows past its checkpoint are produced again)
and a fresh run (``start_step = 0``) starts fresh logs.
"""

from __future__ import annotations

import csv
from pathlib import Path

from dm1.utils.atomic import atomic_path

__all__ = [
    "CSV_NAME",
    "TENSORBOARD_DIR",
    "CSVLog",
    "TensorBoardLog",
    "read_csv_log",
    "tensorboard_available",
    "training_seconds",
]

CSV_NAME = "train_log.csv"
TENSORBOARD_DIR = "tensorboard"


def tensorboard_available() -> bool:
    """Whether ``torch.utils.tensorboard`` imports (the ``tensorboard`` package is installed and works)."""
    try:
        import torch.utils.tensorboard  # noqa: F401
    except ImportError:
        return False
    return True


def read_csv_log(out_dir: Path) -> list[dict]:
    """The rows of ``<out_dir>/train_log.csv`` as dicts of strings (``[]`` without a log)."""
    path = Path(out_dir) / CSV_NAME
    if not path.exists():
        return []
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def training_seconds(out_dir: Path) -> dict[int, float]:
    """Training wall time at each logged step of ``<out_dir>/train_log.csv``: its ``train_s`` column, or
    for logs written before it (2026-12-18) the sum of each row's steps over its ``steps_per_s`` (close,
    not exact: that rate is a running mean)."""
    rows = read_csv_log(out_dir)
    if rows and rows[0].get("train_s"):
        return {int(row["step"]): float(row["train_s"]) for row in rows}
    elapsed, last, out = 0.0, 0, {}
    for row in rows:
        step, rate = int(row["step"]), float(row["steps_per_s"])
        elapsed += (step - last) / max(rate, 1e-9)
        out[step], last = elapsed, step
    return out


class CSVLog:
    """``<out_dir>/train_log.csv``: one row per logged step, header from the first row.

    A row with a column the file does not have yet (a run resumed by a newer dm1) rewrites the file,
    atomically, with the new column added and left empty in the earlier rows.

    Args:
        out_dir: the run folder.
        start_step: the step training continues from; rows with a later step are dropped (atomically).
    """

    def __init__(self, out_dir: Path, start_step: int = 0) -> None:
        self.path = out_dir / CSV_NAME
        self._fields: list[str] | None = None
        self._keep_until(start_step)

    def append(self, row: dict) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self._fields is not None and not set(row) <= set(self._fields):
            self._rewrite(
                read_csv_log(self.path.parent), self._fields + [k for k in row if k not in self._fields]
            )
        new = self._fields is None
        if new:
            self._fields = list(row)
        with self.path.open("a", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=self._fields, restval="")
            if new:
                writer.writeheader()
            writer.writerow(row)

    def _keep_until(self, step: int) -> None:
        if not self.path.exists():
            return
        with self.path.open(newline="") as handle:
            reader = csv.DictReader(handle)
            rows = [row for row in reader if int(row["step"]) <= step]
            fields = list(reader.fieldnames or [])
        if not rows:
            self.path.unlink()
            return
        self._rewrite(rows, fields)

    def _rewrite(self, rows: list[dict], fields: list[str]) -> None:
        with atomic_path(self.path) as tmp, tmp.open("w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=fields, restval="")
            writer.writeheader()
            writer.writerows(rows)
        self._fields = fields

    def close(self) -> None:
        """Nothing to release: every row is written and closed when it is appended."""


class TensorBoardLog:
    """``<out_dir>/tensorboard/``: every numeric entry of a row but ``step`` as a scalar at that step.

    Args:
        out_dir: the run folder.
        start_step: the step training continues from; events an earlier run wrote after it are purged
            (TensorBoard's ``purge_step``).

    Raises:
        ImportError: if the ``tensorboard`` package is not installed (``pip install 'dm1[tb]'``).
    """

    def __init__(self, out_dir: Path, start_step: int = 0) -> None:
        if not tensorboard_available():
            raise ImportError("TensorBoard logging needs the tensorboard package: pip install 'dm1[tb]'")
        from torch.utils.tensorboard import SummaryWriter

        self.path = out_dir / TENSORBOARD_DIR
        self._writer = SummaryWriter(str(self.path), purge_step=start_step + 1)

    def append(self, row: dict) -> None:
        step = int(row["step"])
        for key, value in row.items():
            if key != "step":
                self._writer.add_scalar(key, float(value), step)

    def close(self) -> None:
        self._writer.close()
