"""``studies/success_curve.py``: the kept checkpoints of a run give success against training time."""

from __future__ import annotations

import success_curve

from dm1.recipe import run
from dm1.train import load_checkpoint
from tiny_recipe import TINY


def test_kept_checkpoints_give_a_success_curve(tmp_path):
    out = tmp_path / "run"
    run(TINY.with_(keep_every=10, nfe=(1,), mcap_episodes=0), out, tmp_path / "data")
    (out / "train_log.csv").unlink()  # the wall time comes from each snapshot itself
    success_curve.main(["--run", str(out), "--episodes", "1", "--max-episode-steps", "5"])
    table = (out / "curve" / "curve.md").read_text().splitlines()
    assert [row.split("|")[1].strip() for row in table[2:]] == ["10", "20"]
    kept = [load_checkpoint(path)["train_seconds"] for path in sorted((out / "snapshots").glob("step_*.pt"))]
    assert [row.split("|")[5].strip() for row in table[2:]] == [f"{s:.0f}" for s in kept]
    assert (out / "curve" / "step_0000020_nfe1.json").exists()
