"""``studies/dispersion_seeds.py``: its runs are the presets at their defaults, evaluated on the held-out
seed, and its table pools the seeds of each method."""

from __future__ import annotations

import json

import dispersion_seeds

from dm1.recipe.presets import preset


def test_each_run_is_its_preset_at_the_defaults_with_the_held_out_evaluation():
    recipe = dispersion_seeds.run_recipe("mf_cos", "square", 2, 50)
    expected = preset("mf_cos", "square").with_(seed=2, nfe=(1,), eval_seed=7, num_envs=1)
    assert recipe == expected
    assert recipe.training.train_steps == 34_000 and recipe.evaluation.act_steps == 2
    assert recipe.objective.dispersion == "infonce_cos"


def test_the_image_runs_are_the_image_presets_evaluated_in_two_envs(tmp_path, monkeypatch):
    recipe = dispersion_seeds.run_recipe("mf_disp_image", "can", 1, 50)
    assert recipe == preset("mf_disp_image", "can").with_(seed=1, nfe=(1,), eval_seed=7, num_envs=2)
    assert recipe.objective.dispersion == "infonce_l2" and recipe.data.obs == "image"
    started = []
    monkeypatch.setattr(
        dispersion_seeds, "run_or_collect", lambda recipe, run_dir, *a, **k: started.append(run_dir.name)
    )
    dispersion_seeds.main(["--task", "can", "--obs", "image", "--seeds", "0", "--out", str(tmp_path)])
    assert started == ["mf_image_s0", "mf_disp_image_s0", "mf_cos_image_s0"]


def test_collect_pools_the_finished_seeds_of_each_method(tmp_path, capsys):
    for run, wins in (("mf_s0", 40), ("mf_s1", 35), ("mf_disp_s0", 42)):
        (tmp_path / run).mkdir()
        result = {"task": "square", "nfe": 1, "episodes": 50, "success_rate": wins / 50, "seed": 7}
        (tmp_path / run / "eval_nfe1.json").write_text(json.dumps(result))
    dispersion_seeds.main(["--collect", "--out", str(tmp_path)])
    rows = {row["preset"]: row for row in json.loads((tmp_path / "dispersion_seeds.json").read_text())}
    assert rows["mf"]["pooled"] == [75, 100] and rows["mf_disp"]["pooled"] == [42, 50]
    assert rows["mf_cos"]["pooled"] == [0, 0] and rows["mf_cos"]["pooled_ci95"] is None
    lo, hi = rows["mf"]["pooled_ci95"]
    assert lo < 0.75 < hi
    table = (tmp_path / "dispersion_seeds.md").read_text()
    assert "| mf | 40/50 | 35/50 | - | **0.75** (75/100)" in table and table in capsys.readouterr().out


def test_seeds_and_shards_split_the_chosen_runs_between_processes(tmp_path, monkeypatch):
    started = []
    monkeypatch.setattr(
        dispersion_seeds, "run_or_collect", lambda recipe, run_dir, *a, **k: started.append(run_dir.name)
    )
    for shard in ("0/2", "1/2"):
        dispersion_seeds.main(["--seeds", "1", "2", "--shard", shard, "--out", str(tmp_path)])
        started.append("|")
    assert started == ["mf_s1", "mf_cos_s1", "mf_disp_s2", "|", "mf_disp_s1", "mf_s2", "mf_cos_s2", "|"]


def test_the_table_gives_the_rank_of_each_hooked_layer_and_camera_readout(tmp_path, monkeypatch):
    readouts = ["cond_embed.readout.agentview", "cond_embed.readout.robot0_eye_in_hand"]
    layers = ["cond_embed", *readouts, "time_embed", "interval_embed"]  # embedding_stats' order
    for run in ("mf_image_s0", "mf_image_s1"):
        (tmp_path / run).mkdir()
        (tmp_path / run / "checkpoint.pt").write_bytes(b"")
        result = {"task": "can", "nfe": 1, "episodes": 50, "success_rate": 0.9, "seed": 7}
        (tmp_path / run / "eval_nfe1.json").write_text(json.dumps(result))
    ranks = iter((10.0, 20.0))

    def stats(trained, path):
        rank = next(ranks)
        return {layer: {"effective_rank": rank + i} for i, layer in enumerate(layers)}, None, None

    monkeypatch.setattr(dispersion_seeds, "demonstrations", lambda recipe, data_dir: tmp_path / "demos")
    monkeypatch.setattr(dispersion_seeds, "load_policy", lambda path: path)
    monkeypatch.setattr(dispersion_seeds, "embedding_stats", stats)
    dispersion_seeds.main(["--collect", "--task", "can", "--obs", "image", "--out", str(tmp_path)])
    rows = {row["preset"]: row for row in json.loads((tmp_path / "dispersion_seeds.json").read_text())}
    assert rows["mf_image"]["effective_rank"] == {layer: 15.0 + i for i, layer in enumerate(layers)}
    head, _, mf_row, *_ = (tmp_path / "dispersion_seeds.md").read_text().splitlines()
    columns = [c.strip() for c in head.split("|")[6:-1]]  # after method, 3 seeds and pooled
    assert columns == [
        f"eff. rank {layer}" for layer in ["time_embed", "interval_embed", "cond_embed", *readouts]
    ]
    assert mf_row.endswith("| 18.0 | 19.0 | 15.0 | 16.0 | 17.0 |")  # each under its own column
