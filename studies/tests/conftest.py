"""The study tests import the study programs (``studies/``) and the test helpers of ``tests/`` (a tiny
recipe, fixture writers) by name; the seed and thread fixtures come from the repository's conftest."""

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
for folder in (ROOT / "studies", ROOT / "tests"):
    if str(folder) not in sys.path:
        sys.path.insert(0, str(folder))
