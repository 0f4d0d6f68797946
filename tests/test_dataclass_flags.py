"""dm1.utils.dataclass_flags: every recipe field is a flag with its help, parsed after its annotation,
and only what the command line gives changes the recipe."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field, fields

import pytest

from dm1.recipe import configure
from dm1.recipe.config import PARTS
from dm1.recipe.presets import preset
from dm1.utils.dataclass_flags import add_field_flags, flag_of, given_fields


def test_every_recipe_field_but_the_objective_is_a_flag_with_help():
    recipe = preset("mf_disp", "square")
    text = argparse.ArgumentParser()
    for part in PARTS:
        add_field_flags(text, getattr(recipe, part))
    flags = {a.dest: a for a in text._actions}
    for part in PARTS:
        for f in fields(getattr(recipe, part)):
            if f.name == "objective":
                assert flag_of(f) is None and "objective" not in flags  # the recipe's identity
                continue
            assert f.name in flags, f.name
            assert f.metadata["help"] and "(default: " in flags[f.name].help, f.name


def test_flags_parse_after_their_annotations():
    recipe, _ = configure(
        preset("mf", "lift"),
        [
            "--time-hidden", "none",
            "--layer-norm", "false",
            "--nfe", "1", "5",
            "--options", '{"jvp": "fused"}',
            "--dispersion", "infonce_cos",
            "--alpha", "0.1",
            "--layers", "cond_embed",
            "--lr", "3e-4",
            "--obs-horizon", "2",
        ],
    )  # fmt: skip
    assert recipe.policy.time_hidden is None and recipe.policy.layer_norm is False
    assert recipe.evaluation.nfe == (1, 5) and recipe.objective.options == {"jvp": "fused"}
    assert (recipe.objective.dispersion, recipe.objective.alpha, recipe.objective.layers) == (
        "infonce_cos",
        0.1,
        ("cond_embed",),
    )
    assert recipe.training.lr == 3e-4 and recipe.data.obs_horizon == 2


def test_what_the_command_line_does_not_give_keeps_the_recipe_and_its_task_defaults():
    base = preset("mf_disp", "square")
    recipe, _ = configure(base, ["--seed", "3"])
    assert recipe == base.with_(seed=3)
    assert recipe.training.train_steps == 34_000  # Square's, not the parts' 30 000


def test_alpha_needs_a_dispersion_and_dispersion_none_removes_it(capsys):
    with pytest.raises(SystemExit) as stop:
        configure(preset("mf", "lift"), ["--alpha", "0.1"])
    assert (
        stop.value.code == 2 and "--alpha: recipe 'mf' has no dispersion to weigh" in capsys.readouterr().err
    )
    recipe, _ = configure(preset("mf_disp", "lift"), ["--dispersion", "none"])
    assert recipe.objective.dispersion is None


@dataclass(frozen=True)
class _Example:
    count: int = field(default=2, metadata={"help": "how many"})
    names: tuple[str, ...] = field(default=("a",), metadata={"help": "which"})
    hidden: str = field(default="x", metadata={"flag": None})


def test_a_subset_of_fields_and_only_the_given_values():
    parser = argparse.ArgumentParser()
    add_field_flags(parser, _Example(), names=["count", "names"])
    assert given_fields(parser.parse_args([]), _Example()) == {}
    assert given_fields(parser.parse_args(["--names"]), _Example()) == {"names": ()}
    assert given_fields(parser.parse_args(["--count", "5"]), _Example()) == {"count": 5}
    with pytest.raises(ValueError, match=r"no command-line fields \['hidden'\]"):
        add_field_flags(argparse.ArgumentParser(), _Example(), names=["hidden"])
