"""``studies/learner_ablation.py``: its rows lead from the former defaults to today's ``Recipe`` defaults."""

from __future__ import annotations

import learner_ablation

from dm1.losses import objective_options
from dm1.recipe import Recipe


def test_study_default_row_is_the_recipe_defaults_and_former_row_differs_in_every_factor():
    recipe = Recipe("x")
    rows = dict(learner_ablation.rows(["single", "cumulative", "variants"]))
    default = learner_ablation.with_row(recipe, rows["study_default"])
    assert default.with_(options={}) == recipe
    options = objective_options("meanflow")
    assert options | default.objective.options == options  # the objective's own defaults
    fields = set(recipe.flat())
    former = learner_ablation.FORMER_DEFAULTS
    assert set(former) <= fields
    for name, change in learner_ablation.FACTORS:
        assert rows[name] == former | change and any(former[k] != v for k, v in change.items()), name
    # the cumulative rows end with every factor switched
    assert rows["plain"] == former | {k: v for _, c in learner_ablation.FACTORS for k, v in c.items()}
    assert "upto_1_plain_mse" not in rows  # the same run as the first single row
    assert dict(learner_ablation.rows(["cumulative"]))["upto_1_plain_mse"] == rows["plain_mse"]


def test_rows_run_for_a_recipe_whose_objective_lacks_an_option():
    rf = Recipe("rf").with_(objective="reflow")
    former = dict(learner_ablation.rows(["single"]))["former"]
    assert learner_ablation.with_row(rf, former).objective.options == {}  # adaptive_p is MeanFlow's
    assert learner_ablation.with_row(Recipe("mf"), former).objective.options == {"adaptive_p": 1.0}
