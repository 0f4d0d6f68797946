"""The console scripts of ``pyproject.toml``: each runs one command's ``main`` on ``sys.argv`` and exits
with its status (a ``main`` that returns its result, not a status, exits 0 when it returns)."""

from __future__ import annotations

import importlib
from collections.abc import Callable

__all__ = ["collect", "evaluate", "export", "sweep", "toy", "train", "zoo"]


def _run(module: str) -> Callable[[], None]:
    def entry_point() -> None:
        status = importlib.import_module(module).main()
        raise SystemExit(status if isinstance(status, int) else 0)

    entry_point.__doc__ = f"``{module}.main`` as a console script."
    return entry_point


train = _run("dm1.recipe.run_preset")
sweep = _run("dm1.recipe.sweep")
evaluate = _run("dm1.eval.cli")
export = _run("dm1.deploy.export")
collect = _run("dm1.experts.__main__")
zoo = _run("dm1.zoo.__main__")
toy = _run("dm1.toy.demo")
