"""The package layout: ``src/dm1/`` holds packages only, ``recipes/`` holds recipes only, ``studies/``
is not imported by either, the console scripts run and name themselves, and the names removed in 0.3
are gone (no import hook, no aliases)."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = Path(sysconfig.get_path("scripts"))


def test_the_library_folder_holds_packages_only():
    assert sorted(p.name for p in (ROOT / "src" / "dm1").glob("*.py")) == ["__init__.py"]
    for folder in (ROOT / "src" / "dm1").iterdir():
        if folder.is_dir() and folder.name != "__pycache__":
            assert (folder / "__init__.py").exists(), f"{folder} is not a package"


def test_the_recipes_folder_holds_recipes_only():
    for recipe in (ROOT / "recipes").glob("*.py"):
        text = recipe.read_text()
        assert "RECIPE = " in text and "main(RECIPE)" in text, f"{recipe.name} is not a recipe"
        assert len(text.splitlines()) <= 20, f"{recipe.name} is longer than a recipe page"


#: names removed in 0.3 (CHANGELOG, "Removed"): moved modules, then renamed attributes
_REMOVED_MODULES = ("dm1.run", "dm1.export", "dm1.logging", "dm1.presets", "dm1.train.export", "dm1.analysis")
_REMOVED_ATTRIBUTES = (
    ("dm1.experts", "Episode"),
    ("dm1.experts", "make_env"),
    ("dm1.recipe", "train"),
    ("dm1.recipe", "TrainingConfig"),
    ("dm1.recipe", "PolicyConfig"),
    ("dm1.train", "TrainedPolicy"),
    ("dm1.train", "load_trained_policy"),
)


_REMOVED_CHECK = """
import importlib, json, sys
before = list(sys.meta_path)
import dm1
hook = sys.meta_path != before
gone = []
for name in MODULES:
    try:
        importlib.import_module(name)
    except ModuleNotFoundError:
        gone.append(name)
attributes = [hasattr(importlib.import_module(module), name) for module, name in ATTRIBUTES]
print(json.dumps({"gone": gone, "attributes": attributes, "hook": hook}))
"""


def test_the_names_removed_in_0_3_are_gone_and_importing_dm1_installs_no_hook():
    code = f"MODULES = {_REMOVED_MODULES!r}\nATTRIBUTES = {_REMOVED_ATTRIBUTES!r}\n{_REMOVED_CHECK}"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report == {
        "gone": list(_REMOVED_MODULES),
        "attributes": [False] * len(_REMOVED_ATTRIBUTES),
        "hook": False,
    }


@pytest.mark.parametrize(
    ("command", "expected"),
    [
        ([str(SCRIPTS / "dm1-train"), "--list"], "mf_disp"),
        ([str(SCRIPTS / "dm1-train"), "--help"], "--list"),
        ([str(SCRIPTS / "dm1-eval"), "--help"], "--checkpoint"),
        ([str(SCRIPTS / "dm1-export"), "--help"], "--checkpoint"),
        ([str(SCRIPTS / "dm1-collect"), "--help"], "--task"),
        ([str(SCRIPTS / "dm1-sweep"), "--help"], "--recipes"),
        ([str(SCRIPTS / "dm1-zoo"), "--help"], "check"),
        ([str(SCRIPTS / "dm1-toy"), "--help"], "--methods"),
    ],
)
def test_the_commands_run(command, expected):
    done = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert expected in done.stdout
    if Path(command[0]).name.startswith("dm1-") and "--help" in command:  # a console script, as users meet it
        assert done.stdout.startswith(f"usage: {Path(command[0]).name} "), done.stdout[:80]
        for markup in ("``", ":mod:", ":class:", ":func:", ":data:"):
            assert markup not in done.stdout, f"{command[0]} --help prints reStructuredText ({markup})"


def test_no_library_module_or_library_test_imports_a_study():
    """``studies/`` is not installed: the library, its tests and the recipes stand without it."""
    studies = {path.stem for path in (ROOT / "studies").glob("*.py")}
    assert studies, "studies/ holds no programs"
    for folder in ("src", "tests", "recipes"):
        for path in (ROOT / folder).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, ast.Import):
                    names = [alias.name for alias in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0:
                    names = [node.module or ""]
                else:
                    continue
                for name in names:
                    root = name.split(".")[0]
                    assert root not in studies and root != "studies", f"{path} imports the study {name}"
    entry_points = (ROOT / "pyproject.toml").read_text()
    assert "studies" not in entry_points.split("[project.scripts]")[1].split("[")[0]
