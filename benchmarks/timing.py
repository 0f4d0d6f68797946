"""Interleaved timing: ratios of medians measured side by side (robust to a noisy, shared machine)."""

from __future__ import annotations

import json
import statistics
import time
from collections.abc import Callable
from pathlib import Path

from dm1.utils.atomic import atomic_path

OUT_DIR = Path(__file__).parent / "out"


def interleaved_medians(
    fns: dict[str, Callable[[], object]], rounds: int = 30, warmup: int = 3
) -> dict[str, float]:
    """Median seconds per call of each function, calling them in turn ``rounds`` times."""
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    samples: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(rounds):
        for name, fn in fns.items():
            tic = time.perf_counter()
            fn()
            samples[name].append(time.perf_counter() - tic)
    return {name: statistics.median(values) for name, values in samples.items()}


def interleaved_rates(
    launch: Callable[[str], float], kinds: list[str], rounds: int
) -> tuple[dict[str, list[float]], dict[str, float]]:
    """``launch(kind)`` (a rate, e.g. steps/s of a fresh process) for each kind in turn, ``rounds`` times:
    the samples of each kind and their medians."""
    samples: dict[str, list[float]] = {kind: [] for kind in kinds}
    for _ in range(rounds):
        for kind in kinds:
            samples[kind].append(launch(kind))
    return samples, {kind: statistics.median(values) for kind, values in samples.items()}


def benchmark_rates(
    benchmark, launch: Callable[[str], float], kinds: list[str], rounds: int, **context
) -> dict:
    """:func:`interleaved_rates` once under pytest-benchmark's ``benchmark.pedantic``; the result's
    payload: ``context`` (machine, what was timed...), the rounds, every sample and the medians."""
    samples, medians = benchmark.pedantic(
        interleaved_rates, args=(launch, kinds, rounds), rounds=1, iterations=1
    )
    return context | {"rounds": rounds, "steps_per_s": samples, "median_steps_per_s": medians}


def write_result(name: str, payload: dict) -> Path:
    """Atomically write ``benchmarks/out/<name>.json`` and echo it."""
    path = OUT_DIR / f"{name}.json"
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(payload, indent=2))
    print(json.dumps(payload, indent=2))
    return path
