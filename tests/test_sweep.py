"""``recipes/sweep.py``: recipes come from the recipe files, finished runs are collected, not rerun."""

from __future__ import annotations

import json
import runpy
import sys
from pathlib import Path

import pytest

import dm1.recipe

RECIPES = Path(__file__).resolve().parents[1] / "recipes"
sys.path.insert(0, str(RECIPES))
import sweep  # noqa: E402


def test_every_recipe_file_is_a_sweep_recipe_named_after_it():
    names = sweep.recipe_names()
    assert {"rf", "sc", "mf", "mf_disp", "sc_l2", "sc_cos", "sc_hinge", "sc_cov"} <= set(names)
    tasks = ("lift", "can", "square", "transport")
    recipe_files = [p for p in RECIPES.glob("*.py") if p.stem.endswith(tasks)]
    assert len(recipe_files) >= 17
    for path in recipe_files:
        recipe = runpy.run_path(str(path))["RECIPE"]
        assert path.stem == f"{recipe.name}_{recipe.task}", path


def test_load_recipe_moves_a_recipe_to_another_task():
    square = runpy.run_path(str(RECIPES / "sc_hinge_square.py"))["RECIPE"]
    can = sweep.load_recipe("sc_hinge", "can")
    assert can.task == "can"
    assert can.dispersion_kwargs == square.dispersion_kwargs == {"margin": 2.0}
    assert (can.nfe, can.alpha, can.dispersion) == (square.nfe, square.alpha, square.dispersion)
    with pytest.raises(FileNotFoundError, match=r"no recipe file ddpm_<task>\.py"):
        sweep.load_recipe("ddpm", "lift")


def _fake_result(task, method, nfe, success):
    return {
        "task": task,
        "method": method,
        "nfe": nfe,
        "success_rate": success,
        "success_ci95": [success / 2, (1 + success) / 2],
        "episodes": 50,
        "mean_return": success,
        "latency_ms": 1.0,
    }


def test_finished_runs_are_collected_into_the_table(tmp_path, monkeypatch):
    default_alpha = sweep.load_recipe("mf_disp", "square").alpha  # its runs go to the folder without suffix
    assert default_alpha not in (0.1, 0.5)
    for alpha_dir, success in (("mf_disp_square", 0.7), ("mf_disp_square_alpha0.1", 0.6)):
        for nfe in (1, 2, 5):
            (tmp_path / alpha_dir).mkdir(exist_ok=True)
            result = _fake_result("square", "mf_disp", nfe, success)
            (tmp_path / alpha_dir / f"eval_nfe{nfe}.json").write_text(json.dumps(result))

    def no_training(*args, **kwargs):
        raise AssertionError("a finished run was run again")

    monkeypatch.setattr(dm1.recipe, "run", no_training)
    sweep.main(
        [
            "--tasks",
            "square",
            "--recipes",
            "mf_disp",
            "--alphas",
            "0.1",
            str(default_alpha),
            "--out",
            str(tmp_path),
        ]
    )
    rows = json.loads((tmp_path / "summary.json").read_text())
    assert [(r["alpha"], r["nfe"], r["success_rate"]) for r in rows] == [
        (0.1, 1, 0.6),
        (0.1, 2, 0.6),
        (0.1, 5, 0.6),
        (default_alpha, 1, 0.7),
        (default_alpha, 2, 0.7),
        (default_alpha, 5, 0.7),
    ]
    table = (tmp_path / "summary.md").read_text()
    (tmp_path / "mf_disp_square_alpha0.1" / "eval_nfe5.json").unlink()
    sweep.main(
        [
            "--tasks",
            "square",
            "--recipes",
            "mf_disp",
            "mf",
            "--alphas",
            "0.1",
            "--out",
            str(tmp_path),
            "--collect",
        ]
    )
    rows = json.loads((tmp_path / "summary.json").read_text())
    assert [(r["alpha"], r["nfe"]) for r in rows] == [(0.1, 1), (0.1, 2)]  # mf: nothing run, nothing found
    assert "| square | mf_disp | 0.1 | 1 | 0.600 | [0.300, 0.800] | 50 |" in table
    assert not list(tmp_path.glob(".*.tmp"))
