"""Training logs under a run folder: ``train_log.csv`` always, TensorBoard events when installed.

Both take the rows :class:`~dm1.train.Trainer` produces (``{"step": int, "lr": float, "steps_per_s": float,
"loss_*": float, ...}``). Both open at the step training starts from and drop what an earlier run logged
after it, so that a resumed run's logs hold each step once (the rows past its checkpoint are produced again)
and a fresh run (``start_step = 0``) starts fresh logs.
"""

from __future__ import annotations

import csv
from pathlib import Path

from dm1.atomic import atomic_path

__all__ = ["CSV_NAME", "TENSORBOARD_DIR", "CSVLog", "TensorBoardLog", "tensorboard_available"]

CSV_NAME = "train_log.csv"
TENSORBOARD_DIR = "tensorboard"


def tensorboard_available() -> bool:
    """Whether ``torch.utils.tensorboard`` imports (the ``tensorboard`` package is installed and works)."""
    try:
        import torch.utils.tensorboard  # noqa: F401
    except ImportError:
        return False
    return True


class CSVLog:
    """``<out_dir>/train_log.csv``: one row per logged step, header from the first row.

    Args:
        out_dir: the run folder.
        start_step: the step training continues from; rows with a later step are dropped (atomically).
    """

    def __init__(self, out_dir: Path, start_step: int = 0) -> None:
        self.path = out_dir / CSV_NAME
        self._keep_until(start_step)

    def append(self, row: dict) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        new = not self.path.exists()
        with self.path.open("a", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=list(row))
            if new:
                writer.writeheader()
            writer.writerow(row)

    def _keep_until(self, step: int) -> None:
        if not self.path.exists():
            return
        with self.path.open(newline="") as handle:
            rows = [row for row in csv.DictReader(handle) if int(row["step"]) <= step]
        if not rows:
            self.path.unlink()
            return
        with atomic_path(self.path) as tmp, tmp.open("w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)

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
