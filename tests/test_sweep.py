"""``python -m dm1.recipe.sweep``: recipes come from the presets, finished runs are collected, not rerun."""

from __future__ import annotations

import json
import runpy
from dataclasses import replace
from pathlib import Path

import pytest

import dm1.recipe
from dm1.recipe import sweep
from dm1.recipe.presets import PRESETS, on_task, preset
from dm1.tasks import TASKS

RECIPES = Path(__file__).resolve().parents[1] / "recipes"


def test_every_recipe_file_runs_its_preset():
    assert {"rf", "sc", "mf", "mf_disp", "sc_l2", "sc_cos", "sc_hinge", "sc_cov"} <= set(PRESETS)
    # one name order: recipes/<method>_<task>.py runs preset <method>, <method>_<task>_image.py runs
    # preset <method>_image; ft_<...>_<task>.py fine-tune a pretrained policy instead (test_finetune_ppo.py)
    recipe_files = [p for p in RECIPES.glob("*.py") if not p.stem.startswith("ft_")]
    assert len(recipe_files) >= 25
    for path in recipe_files:
        recipe = runpy.run_path(str(path))["RECIPE"]
        image = recipe.data.obs == "image"
        assert image == recipe.name.endswith("_image"), path
        expected = f"{recipe.name.removesuffix('_image')}_{recipe.task}" + ("_image" if image else "")
        assert path.stem == expected, path
        assert recipe.task in TASKS and recipe == preset(recipe.name, recipe.task), path
    image_files = sorted(RECIPES.glob("*_image.py"))
    assert {p.stem for p in image_files} >= {
        "mf_disp_lift_image",
        "mf_disp_can_image",
        "mf_cos_can_image",
        "mf_can_image",
        "rf_can_image",
        "mf_disp_square_image",
        "mf_square_image",
    }
    for path in image_files:  # <method>_<task>_image.py runs preset <method>_image on <task>
        recipe = runpy.run_path(str(path))["RECIPE"]
        assert path.stem == f"{recipe.name.removesuffix('_image')}_{recipe.task}_image", path
        assert recipe == preset(recipe.name, recipe.task) and recipe.data.obs == "image", path


def test_a_preset_moves_to_another_task():
    square, can = preset("sc_hinge"), preset("sc_hinge", "can")
    assert (square.task, can.task) == ("square", "can")
    assert can.objective.dispersion_kwargs == {"margin": 2.0}
    assert can.objective == square.objective
    # the task's executed actions (Square's 2 of 4) stay with Square; the rest of the evaluation is the preset's
    assert (square.evaluation.act_steps, can.evaluation.act_steps) == (2, None)
    assert replace(can.evaluation, act_steps=2) == square.evaluation
    with pytest.raises(ValueError, match=r"unknown preset 'sc_hing' \(did you mean 'sc_hinge'"):
        preset("sc_hing", "lift")


def test_a_low_dim_preset_takes_its_tasks_defaults_and_leaves_them_on_another_task():
    from dm1.recipe import Recipe

    defaults, lift = Recipe("x").flat(), preset("mf_disp", "lift").flat()
    assert not TASKS["lift"].recipes.low_dim  # the reference task: the parts' defaults
    for task, spec in TASKS.items():
        recipe = preset("mf_disp", task).flat()
        for name, value in spec.recipes.low_dim.items():
            assert recipe[name] == value != defaults[name], (task, name)
            assert lift[name] == defaults[name], name  # the preset's own value is Square's default task's
    assert preset("mf_disp", "can").flat()["act_steps"] is None  # Square's act_steps stays on Square
    image_square, image_lift = preset("mf_disp_image", "square").training, preset("mf_disp_image").training
    for optimiser_field in ("lr", "warmup_steps", "min_lr_ratio"):  # an image preset keeps its own schedule
        assert getattr(image_square, optimiser_field) == getattr(image_lift, optimiser_field), optimiser_field


def test_an_image_preset_takes_its_tasks_image_defaults_and_leaves_them_on_another_task():
    lift = preset("mf_disp_image").flat()
    image_defaults = {task: spec.recipes.image for task, spec in TASKS.items() if spec.recipes.image}
    assert {"can", "square"} <= set(image_defaults) and "lift" not in image_defaults
    for name in ("mf_disp_image", "mf_cos_image", "mf_image", "rf_image"):
        for task, defaults in image_defaults.items():
            on = preset(name, task).flat()
            for field_name, value in defaults.items():
                assert on[field_name] == value != lift[field_name], (name, task, field_name)
            back = preset(name, task)
            assert on_task(back, "lift").flat() == preset(name, "lift").flat()  # nothing of the task stays
        # what Square alone sets (its curve's kept checkpoints, 2 executed actions) does not reach Can
        can, square = preset(name, "can").flat(), preset(name, "square").flat()
        assert (can["keep_every"], can["act_steps"]) == (None, None)
        assert (square["keep_every"], square["act_steps"]) == (8_000, 2)
    assert lift["cameras"] == ("robot0_eye_in_hand",) and lift["lr"] == 3e-4
    assert preset("mf_image", "can").objective.dispersion is None
    for image, low_dim in (("mf_disp_image", "mf_disp"), ("mf_cos_image", "mf_cos")):  # one dispersion each
        assert preset(image, "can").objective.dispersion == preset(low_dim, "can").objective.dispersion
        assert preset(image, "can").objective.alpha == preset(low_dim, "can").objective.alpha
    assert preset("mf_disp_image").objective.dispersion == "infonce_l2"
    assert preset("rf_image", "can").evaluation.nfe == (1, 2, 5, 128)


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
    default_alpha = preset("mf_disp", "square").objective.alpha  # its runs go to the folder without suffix
    assert default_alpha not in (0.1, 0.5)
    for alpha_dir, success in (("mf_disp_square", 0.7), ("mf_disp_square_alpha0.1", 0.6)):
        for nfe in (1, 2, 5):
            (tmp_path / alpha_dir).mkdir(exist_ok=True)
            result = _fake_result("square", "mf_disp", nfe, success)
            (tmp_path / alpha_dir / f"eval_nfe{nfe}.json").write_text(json.dumps(result))

    def no_training(*args, **kwargs):
        raise AssertionError("a finished run was run again")

    monkeypatch.setattr(dm1.recipe.runner, "run", no_training)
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


def test_a_preset_runs_from_the_package(monkeypatch, tmp_path, capsys):
    from dm1.recipe.run_preset import main as run_main

    seen = []
    monkeypatch.setattr(
        dm1.recipe.runner, "run", lambda recipe, out, *a, **k: seen.append((recipe, out)) or []
    )
    run_main(["sc_hinge", "--task", "can", "--train-steps", "7", "--out", str(tmp_path / "o")])
    ((recipe, out),) = seen
    assert recipe == preset("sc_hinge", "can").with_(train_steps=7) and out == tmp_path / "o"
    with pytest.raises(SystemExit) as stop:
        run_main(["mf_dips"])
    assert stop.value.code == 2
    assert "dm1-train: error: unknown preset 'mf_dips' (did you mean 'mf_disp'" in capsys.readouterr().err
    run_main(["--list"])
    listed = dict(line.split(maxsplit=1) for line in capsys.readouterr().out.splitlines()[1:])
    assert listed.keys() == PRESETS.keys()
    assert (
        listed["mf_disp"]
        == "MeanFlowLoss + InfoNCEL2 (alpha 0.02), low-dim observations, task square, NFE 1 2 5"
    )
    assert listed["dp_image"].startswith("DDPMLoss, images (") and "NFE 100 10 1" in listed["dp_image"]
    run_main(["--help"])
    help_text = capsys.readouterr().out
    assert (
        help_text.startswith("usage: dm1-train PRESET") and "``" not in help_text and ":mod:" not in help_text
    )
