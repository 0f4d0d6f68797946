"""``studies/efficiency_study.py``: rows are valid recipes, plans are kept, and the table ranks by 1-NFE success."""

from __future__ import annotations

import json
from pathlib import Path

import efficiency_study
import pytest

from dm1.recipe.presets import preset


@pytest.mark.parametrize("wave", sorted(efficiency_study.WAVES))
def test_every_row_is_a_valid_recipe_and_names_are_unique(wave):
    rows = efficiency_study.WAVES[wave]
    assert len({name for name, _ in rows}) == len(rows)
    for _, changes in rows:
        preset("mf_disp", "square").with_(**changes)  # raises on an unknown field or a bad value


def _result(run_dir: Path, nfe: int, wins: int, episodes: int = 20) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / f"eval_nfe{nfe}.json").write_text(
        json.dumps(
            {"nfe": nfe, "episodes": episodes, "success_rate": wins / episodes, "success_ci95": [0.0, 1.0]}
        )
    )


def test_plans_are_kept_and_the_table_ranks_by_one_step_success(tmp_path, monkeypatch):
    probes = []
    monkeypatch.setattr(
        efficiency_study, "measured_rate", lambda recipe, dataset, steps: probes.append(1) or 10.0
    )
    monkeypatch.setattr(efficiency_study.runner, "load_dataset", lambda recipe, data: None)
    recipe = preset("mf_disp", "square")
    assert efficiency_study.planned_steps(recipe, tmp_path / "a", tmp_path / "d.hdf5", 60.0, 5) == 600
    assert efficiency_study.planned_steps(recipe, tmp_path / "a", tmp_path / "d.hdf5", 999.0, 5) == 600
    assert len(probes) == 1  # the second call read the stored plan
    rows = [("a", {}), ("b", {"lr": 1e-3}), ("c", {"width": 8})]
    _result(tmp_path / "a", 1, 3)
    _result(tmp_path / "a", 5, 6)
    _result(tmp_path / "b", 1, 9)
    table = efficiency_study.table(rows, tmp_path, (1, 5)).splitlines()
    assert [line.split(" | ")[0] for line in table[2:]] == ["| b", "| a", "| c"]
    assert "3/20" in table[3] and "0.50" in table[3] and "| 600 |" in table[3]  # 3/20 over 6/20
    assert table[4].startswith("| c | width=8 | - | - |")
    one = efficiency_study.table(rows, tmp_path, (1,)).splitlines()
    assert "/ NFE" not in one[0] and one[0].count("|") == len(one[1].split("---")) and "9/20" in one[2]
