"""Noise-prediction loss against training step for three implementations of Diffusion Policy on the same
data: dm1's (``train_log.csv``, column ``loss_ddpm``), the plain-torch page's (``studies/plain_ddpm.py``,
``<out>_train_log.csv``) and LeRobot's (``lerobot-train``'s console log, ``step:N ... loss:X``).

``python studies/loss_curves.py --window 300 --dm1 runs/dp/square_1x/train_log.csv \\
    --plain runs/plain_ddpm/square_train_log.csv --lerobot logs/lane3.log``

Each column is the mean of that run's logged losses whose step falls in ``(end - window, end]``. All
three are the same quantity (the MSE between the predicted and the drawn noise over a batch of 256, the
level drawn uniformly from 100), so equal curves mean equal fits; the rows a log lacks are blank.
"""

from __future__ import annotations

import argparse
import csv
import re

import numpy as np


def dm1_log(path: str) -> dict[int, float]:
    with open(path, newline="") as f:
        return {int(row["step"]): float(row["loss_ddpm"]) for row in csv.DictReader(f)}


def plain_log(path: str) -> dict[int, float]:
    with open(path, newline="") as f:
        return {int(row["step"]): float(row["loss"]) for row in csv.DictReader(f)}


def lerobot_log(path: str) -> dict[int, float]:
    with open(path, errors="replace") as f:
        text = f.read()
    return {int(step): float(loss) for step, loss in re.findall(r"step:(\d+) .*?loss:([0-9.]+)", text)}


def windows(curves: dict[str, dict[int, float]], window: int) -> list[dict]:
    """One row per window end: ``{"step": end, name: mean loss or None}``."""
    last = max(max(c) for c in curves.values() if c)
    rows = []
    for end in range(window, last + window, window):
        row = {"step": end}
        for name, curve in curves.items():
            values = [loss for step, loss in curve.items() if end - window < step <= end]
            row[name] = float(np.mean(values)) if values else None
        rows.append(row)
    return rows


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--dm1", help="dm1's train_log.csv")
    p.add_argument("--plain", help="the plain page's *_train_log.csv")
    p.add_argument("--lerobot", help="lerobot-train's console log")
    p.add_argument("--window", type=int, default=300)
    args = p.parse_args(argv)
    readers = {"dm1": dm1_log, "plain": plain_log, "lerobot": lerobot_log}
    curves = {name: read(getattr(args, name)) for name, read in readers.items() if getattr(args, name)}
    if not curves:
        p.error("name at least one log")
    rows = windows(curves, args.window)
    print(" | ".join(["step", *curves]))
    for row in rows:
        print(" | ".join([str(row["step"]), *("" if row[n] is None else f"{row[n]:.4f}" for n in curves)]))


if __name__ == "__main__":
    main()
