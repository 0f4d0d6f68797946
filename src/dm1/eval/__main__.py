"""``python -m dm1.eval``: see :mod:`dm1.eval.cli`."""

from dm1.eval.cli import main

if __name__ == "__main__":
    main()
