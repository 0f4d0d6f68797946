"""The package layout: ``src/dm1/`` holds packages only, ``recipes/`` holds recipes only, the console
scripts run, and every module moved in 0.2.0 still imports (and runs with ``python -m``) under its old
name, as the same module object, with a DeprecationWarning."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

import dm1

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


_OLD_NAMES = r"""
import importlib, json, sys, warnings
import dm1
report = {}
for old, new in dm1.MOVED.items():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        module = importlib.import_module(old)
    report[old] = {
        "same": module is importlib.import_module(new),
        "spec": module.__spec__.name,
        "warned": [str(w.message) for w in caught if w.category is DeprecationWarning],
    }
import dm1.logging.topics, dm1.rollout_log.topics
report["submodule"] = dm1.logging.topics is dm1.rollout_log.topics
from dm1.export import export_policy
from dm1.deploy import export_policy as new_export_policy
report["name"] = export_policy is new_export_policy
print(json.dumps(report))
"""


def test_every_moved_module_imports_under_its_old_name_as_the_same_module_with_a_warning():
    done = subprocess.run([sys.executable, "-c", _OLD_NAMES], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report.pop("submodule") and report.pop("name")
    assert set(report) == set(dm1.MOVED)
    for old, seen in report.items():
        assert seen["same"], f"{old} is another module object than {dm1.MOVED[old]}"
        assert seen["spec"] == dm1.MOVED[old], f"{old} left its spec on {dm1.MOVED[old]}"
        assert any(f"{old} moved to {dm1.MOVED[old]}" in w for w in seen["warned"]), old


def test_a_name_that_never_existed_still_fails_to_import():
    with pytest.raises(ModuleNotFoundError):
        __import__("dm1.no_such_module")
    with pytest.raises(ModuleNotFoundError):
        __import__("dm1.logging.no_such_module")


@pytest.mark.parametrize(
    ("command", "expected"),
    [
        ([sys.executable, "-m", "dm1.run", "--list"], "mf_disp"),  # an old ``python -m`` name
        ([sys.executable, "-m", "dm1.export", "--help"], "--checkpoint"),  # an old package name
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
    """``studies/`` is not installed: the library, its tests, recipes and benchmarks stand without it."""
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


@pytest.mark.parametrize(
    ("module", "old", "new"),
    [
        ("dm1.experts", "Episode", "ExpertEpisode"),
        ("dm1.experts", "make_env", "make_expert_env"),
        ("dm1.recipe", "train", "train_policy"),
        ("dm1.recipe", "TrainingConfig", "TrainConfig"),
        ("dm1.recipe.config", "TrainingConfig", "TrainConfig"),
        ("dm1.recipe", "PolicyConfig", "VelocityNetConfig"),
        ("dm1.train", "TrainedPolicy", "LoadedPolicy"),
        ("dm1.train", "load_trained_policy", "load_policy"),
    ],
)
def test_a_renamed_attribute_still_resolves_to_the_new_one_with_a_warning(module, old, new):
    import importlib

    package = importlib.import_module(module)
    with pytest.warns(DeprecationWarning, match=f"{module}.{old} moved to {module}.{new}"):
        assert getattr(package, old) is getattr(package, new)
