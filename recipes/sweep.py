"""Run several presets in turn and write one table: ``python -m dm1.sweep`` (see :mod:`dm1.sweep`)."""

from dm1.sweep import main

if __name__ == "__main__":
    main()
