"""dm1's command-line helpers: argparse types (:mod:`~dm1.cli.types`), the one mapping of detected faults
to a line on stderr and an exit status (:mod:`~dm1.cli.errors`), and the console scripts of
``pyproject.toml`` (:mod:`~dm1.cli.entry_points`), each the ``main`` of the package it belongs to:
``dm1-train`` (:mod:`dm1.recipe.run_preset`), ``dm1-sweep`` (:mod:`dm1.recipe.sweep`), ``dm1-eval``
(:mod:`dm1.eval`), ``dm1-export`` (:mod:`dm1.deploy`), ``dm1-collect`` (:mod:`dm1.experts`), ``dm1-zoo``
(:mod:`dm1.zoo`), and ``dm1-toy`` (:mod:`dm1.toy`)."""
