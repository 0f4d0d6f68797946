"""The python in the README and in docs/own-network.md runs as written: each file's ```python blocks,
in order, in one namespace (a block may use what an earlier one defined)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)


def python_blocks(path: Path) -> list[str]:
    return _BLOCK.findall(path.read_text())


@pytest.mark.parametrize("name", ["README.md", "docs/own-network.md"])
def test_the_python_blocks_run_in_order(name, tmp_path, monkeypatch):
    blocks = python_blocks(ROOT / name)
    assert blocks, f"{name} has no python block"
    monkeypatch.chdir(tmp_path)  # whatever a block writes stays out of the checkout
    namespace: dict = {"__name__": f"docs_{Path(name).stem}"}
    for i, block in enumerate(blocks):
        exec(compile(block, f"{name}[python block {i}]", "exec"), namespace)


def test_the_block_finder_sees_every_block():
    text = "a\n```python\nx = 1\n```\nb\n```bash\nls\n```\n```python\ny = x\n```\n"
    path = Path(__file__).parent / "_blocks.md"
    try:
        path.write_text(text)
        assert python_blocks(path) == ["x = 1\n", "y = x\n"]
    finally:
        path.unlink()
