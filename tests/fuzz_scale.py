"""How many mutants the fuzz tests try: their ``make test`` counts times ``DM1_FUZZ_SCALE`` (default 1),
which ``pytest --fuzz-scale N`` sets (``tests/conftest.py``). Read at import, so hypothesis decorators
can use it."""

from __future__ import annotations

import os


def fuzz_scale() -> int:
    """The multiplier of every fuzz test's mutant count (an integer >= 1)."""
    text = os.environ.get("DM1_FUZZ_SCALE", "1")
    if not text.isdigit() or int(text) < 1:
        raise ValueError(f"DM1_FUZZ_SCALE must be an integer >= 1, got {text!r}")
    return int(text)
