"""A progress bar for :func:`dm1.eval.evaluate`: counted episodes, successes so far, env steps/s.

Evaluations of long tasks run for minutes per NFE; the bar shows that they move. Rollouts report each
batch of newly counted episodes through an :data:`EpisodeProgress` callback, in-process for one env and
through the workers' result queue for several (:mod:`dm1.eval.workers`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

from tqdm.auto import tqdm

__all__ = ["EpisodeProgress", "ProgressBar"]

EpisodeProgress = Callable[[int, Sequence[bool], int], None]
"""``(env_index, successes of the episodes just counted, control steps that env has collected)``."""


class ProgressBar:
    """``tqdm`` bar over ``total`` counted episodes; call it as an :data:`EpisodeProgress`.

    Its postfix shows ``success=<successes>/<counted>`` and ``steps_s`` (control steps per second over all
    envs since the bar opened). Use as a context manager, or call :meth:`close`.
    """

    def __init__(self, total: int, desc: str = "eval") -> None:
        self.bar = tqdm(total=total, desc=desc, unit="ep", dynamic_ncols=True)
        self.successes = 0
        self._frames: dict[int, int] = {}
        self._start = time.monotonic()

    def __call__(self, env_index: int, successes: Sequence[bool], frames: int) -> None:
        self._frames[env_index] = frames
        self.successes += sum(successes)
        self.bar.update(len(successes))
        rate = sum(self._frames.values()) / max(time.monotonic() - self._start, 1e-9)
        self.bar.set_postfix(success=f"{self.successes}/{self.bar.n}", steps_s=f"{rate:.0f}", refresh=False)
        self.bar.refresh()

    def close(self) -> None:
        self.bar.close()

    def __enter__(self) -> ProgressBar:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
