"""Training loop pieces: schedule, EMA, NaN guard, and a real decrease of the loss."""

from __future__ import annotations

import csv
import itertools
import math

import pytest
import torch
from tensordict import TensorDict

from checkpoint_mutation import rewritten
from dm1.data.normalize import MinMaxNormalizer
from dm1.losses import Dispersion, InfoNCEL2, MeanFlowLoss, ReFlowLoss
from dm1.nn import FlowVelocityNet, MLPObsEncoder
from dm1.train import (
    EMA,
    CheckpointError,
    LogConfig,
    NonFiniteLossError,
    TrainConfig,
    Trainer,
    load_checkpoint,
    train,
    warmup_cosine,
)
from dm1.train.logs import CSVLog, read_csv_log, training_seconds
from dm1.train.trainer import FiniteGuard


def test_warmup_cosine_shape():
    opt = torch.optim.SGD([torch.nn.Parameter(torch.zeros(1))], lr=1.0)
    sched = warmup_cosine(opt, total_steps=100, warmup_steps=10, min_lr_ratio=0.1)
    lrs = []
    for _ in range(100):
        lrs.append(sched.get_last_lr()[0])
        opt.step()
        sched.step()
    assert lrs[0] == pytest.approx(0.1) and lrs[9] == pytest.approx(1.0)
    assert lrs[-1] == pytest.approx(0.1, abs=1e-3) and all(a >= b for a, b in itertools.pairwise(lrs[9:]))


def test_ema_copies_first_then_averages_and_stays_in_eval():
    net = torch.nn.Linear(2, 2)
    ema = EMA(net, decay=0.5, warmup=False)
    with torch.no_grad():
        net.weight.add_(1.0)
    ema.update(net)  # the first update copies: the average never holds the initial weights
    torch.testing.assert_close(ema.module.weight, net.weight)
    with torch.no_grad():
        net.weight.add_(1.0)
    before = ema.module.weight.clone()
    ema.update(net)
    torch.testing.assert_close(ema.module.weight, 0.5 * before + 0.5 * net.weight)
    assert ema.updates == 2
    ema.train()
    assert not ema.module.training and not ema.module.weight.requires_grad


def test_ema_warmup_decay():
    ema = EMA(torch.nn.Linear(2, 2), decay=0.999)
    assert ema.decay_at(2) == pytest.approx(3 / 12)
    assert ema.decay_at(10**6) == 0.999
    assert EMA(torch.nn.Linear(2, 2), decay=0.999, warmup=False).decay_at(2) == 0.999


def _objective():
    net = FlowVelocityNet((2, 2), MLPObsEncoder(2, hidden=16, out_dim=8), width=32, depth=1)
    return ReFlowLoss(net)


def _batch(gen):
    obs = torch.rand(64, 1, 2, generator=gen) * 2 - 1
    return TensorDict({"observation": obs, "action": obs.expand(64, 2, 2).clone() * 0.8}, [64])


def test_training_lowers_the_loss():
    gen = torch.Generator().manual_seed(0)
    result = train(
        _objective(),
        lambda: _batch(gen),
        TrainConfig(train_steps=300, lr=3e-3, warmup_steps=10, min_lr_ratio=1.0),
        log=LogConfig(log_every=50),
    )
    losses = [row["loss_reflow"] for row in result.history]
    assert losses[-1] < 0.5 * losses[0]
    assert result.ema is not None and len(result.history) == 6


def _batches_with_nan(key: str, at_call: int):
    """Batches from :func:`_batch`; the ``at_call``-th (1-based) has a NaN in ``key``."""
    gen = torch.Generator().manual_seed(0)
    calls = {"n": 0}

    def batches():
        calls["n"] += 1
        td = _batch(gen)
        if calls["n"] == at_call:
            td[key].view(-1)[0] = float("nan")
        return td

    return batches


def test_non_finite_loss_names_step_and_term():
    with pytest.raises(NonFiniteLossError, match=r"step 3: loss term 'loss_reflow'"):
        train(_objective(), _batches_with_nan("observation", 4), TrainConfig(train_steps=10, warmup_steps=1))


def test_normalizer_round_trip_and_state():
    data = torch.randn(50, 3, 4) * torch.tensor([1.0, 5.0, 0.0, 2.0])
    norm = MinMaxNormalizer.from_data({"observation": data})
    td = norm.normalize(TensorDict({"observation": data.clone()}, [50]))
    assert td["observation"].min().item() == pytest.approx(-1) and td[
        "observation"
    ].max().item() == pytest.approx(1)
    assert (td["observation"][..., 2] == 0).all()  # constant feature
    torch.testing.assert_close(norm.denormalize(td)["observation"], data, atol=1e-5, rtol=1e-5)
    clone = MinMaxNormalizer.from_state(norm.state())
    torch.testing.assert_close(
        clone.normalize_tensor("observation", data), norm.normalize_tensor("observation", data)
    )
    with pytest.raises(ValueError, match="invalid normaliser state"):
        MinMaxNormalizer.from_state({"keys": ["a"]})
    with pytest.raises(ValueError, match="high < low"):
        MinMaxNormalizer({"a": (torch.ones(2), torch.zeros(2))})
    with pytest.raises(ValueError, match="'a': every feature is constant"):  # e.g. damaged, re-hashed stats
        MinMaxNormalizer({"a": (torch.ones(2), torch.ones(2))})
    MinMaxNormalizer({"a": (torch.zeros(2), torch.tensor([0.0, 1.0]))})  # one constant feature is a dataset's


class _Killed(Exception):
    pass


def _run(out_dir, steps=40, kill_at=None, resume=False, dispersion=False, tensorboard=None, **config_kwargs):
    torch.manual_seed(0)
    net = FlowVelocityNet((2, 2), MLPObsEncoder(2, hidden=16, out_dim=8), width=32, depth=1)
    disp = Dispersion(net, ["time_embed", "cond_embed"], InfoNCEL2(0.5), 0.5) if dispersion else None
    objective = MeanFlowLoss(net, dispersion=disp)
    gen = torch.Generator().manual_seed(1)
    config = TrainConfig(train_steps=steps, lr=3e-3, warmup_steps=5, min_lr_ratio=1.0, **config_kwargs)
    trainer = Trainer(
        objective,
        lambda: _batch(gen),
        config,
        log=LogConfig(log_every=1, checkpoint_every=10, tensorboard=tensorboard),
        out_dir=out_dir,
        batch_generator=gen,
        extra_state={"note": "hello"},
        resume=resume,
    )

    def on_log(row):
        if kill_at is not None and row["step"] == kill_at:
            raise _Killed

    try:
        trainer.run(on_log)
    except _Killed:
        pass
    return trainer


def _losses(out_dir):
    with (out_dir / "train_log.csv").open() as handle:
        return [(int(r["step"]), float(r["loss_meanflow"])) for r in csv.DictReader(handle)]


def test_resume_reproduces_the_uninterrupted_loss_sequence(tmp_path):
    uninterrupted = _run(tmp_path / "straight", dispersion=True)
    _run(tmp_path / "killed", kill_at=25, dispersion=True)  # last checkpoint at step 20
    assert Trainer.load_extra_state(tmp_path / "killed" / "checkpoint.pt") == {"note": "hello"}
    resumed = _run(tmp_path / "killed", resume=True, dispersion=True)
    assert resumed.step == 40
    straight, killed = _losses(tmp_path / "straight"), _losses(tmp_path / "killed")
    assert [s for s, _ in killed] == list(range(1, 41))
    assert killed == straight
    # the EMA (its warm-up depends on the update count, restored too) ends on the same weights
    assert resumed.ema.updates == uninterrupted.ema.updates == 40
    for key, value in uninterrupted.ema.module.state_dict().items():
        torch.testing.assert_close(resumed.ema.module.state_dict()[key], value, rtol=0, atol=0)
    assert not list(tmp_path.rglob("*.tmp"))


def test_kept_checkpoints(tmp_path):
    trainer = _run(tmp_path, steps=30, keep_every=20)
    assert sorted(p.name for p in (tmp_path / "snapshots").iterdir()) == ["step_0000020.pt"]
    assert trainer.snapshot_path(20).exists()
    assert load_checkpoint(trainer.snapshot_path(20), required=("step",))["step"] == 20
    with pytest.raises(ValueError, match="keep_every"):
        TrainConfig(train_steps=3, keep_every=0)


def _tensorboard_events(run_dir):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    return EventAccumulator(str(run_dir / "tensorboard")).Reload()


def test_tensorboard_scalars_equal_the_csv_across_a_resume(tmp_path):
    _run(tmp_path, kill_at=25, tensorboard=True)  # events up to step 25, checkpoint at 20
    _run(tmp_path, resume=True, tensorboard=True)
    events = _tensorboard_events(tmp_path)
    scalars = [(e.step, e.value) for e in events.Scalars("loss_meanflow")]
    csv_rows = _losses(tmp_path)
    assert [s for s, _ in scalars] == list(range(1, 41))  # steps 21-25 purged, then logged once
    assert [s for s, _ in scalars] == [s for s, _ in csv_rows]
    torch.testing.assert_close(
        torch.tensor([v for _, v in scalars]), torch.tensor([v for _, v in csv_rows]), rtol=1e-6, atol=0
    )
    assert {"lr", "steps_per_s", "mse"} <= set(events.Tags()["scalars"])


def test_tensorboard_is_optional(tmp_path, monkeypatch):
    _run(tmp_path / "off", steps=3, tensorboard=False)
    assert (tmp_path / "off" / "train_log.csv").exists()
    assert not (tmp_path / "off" / "tensorboard").exists()
    for module in ("dm1.train.trainer", "dm1.train.logs"):  # as if the package were not installed
        monkeypatch.setattr(f"{module}.tensorboard_available", lambda: False)
    _run(tmp_path / "auto", steps=3)
    assert (tmp_path / "auto" / "train_log.csv").exists()
    assert not (tmp_path / "auto" / "tensorboard").exists()
    with pytest.raises(ImportError, match=r"pip install 'dm1\[tb\]'"):
        _run(tmp_path / "forced", steps=3, tensorboard=True)


def test_corrupt_and_mismatched_checkpoints(tmp_path):
    trainer = _run(tmp_path / "a", steps=10)
    path = tmp_path / "a" / "checkpoint.pt"
    data = path.read_bytes()
    (tmp_path / "trunc.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match=r"trunc\.pt: not a readable checkpoint"):
        trainer.load(tmp_path / "trunc.pt")
    torch.save({"weights": torch.zeros(1), "obj": TrainConfig(train_steps=1)}, tmp_path / "pickled.pt")
    with pytest.raises(CheckpointError, match=r"pickled\.pt: refused by torch\.load\(weights_only=True\)"):
        trainer.load(tmp_path / "pickled.pt")
    torch.save({"weights": torch.zeros(1)}, tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="not a dm1 checkpoint"):
        trainer.load(tmp_path / "foreign.pt")
    other = Trainer(
        ReFlowLoss(FlowVelocityNet((2, 2), MLPObsEncoder(2), width=64, depth=1)),
        lambda: None,
        TrainConfig(train_steps=10),
    )
    with pytest.raises(CheckpointError, match="does not match"):
        other.load(path)
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        other.load(tmp_path / "missing.pt")


def test_resume_refuses_counters_that_an_exact_resume_cannot_use(tmp_path):
    from checkpoint_mutation import rewritten

    _run(tmp_path / "a", steps=10)
    path = tmp_path / "a" / "checkpoint.pt"
    cases = [
        (lambda s: s["optimizer"].update(state={}), r"step 10 but the optimizer state is empty"),
        (
            lambda s: s["scheduler"].update(last_epoch=3),
            r"the schedule is at step 3, the checkpoint at step 10",
        ),
        (lambda s: s.update(ema_updates=11), r"11 EMA updates after 10 steps"),
    ]
    trainer = _run(tmp_path / "b", steps=10)
    for change, message in cases:
        bad = rewritten(path, tmp_path / "bad.pt", change)
        with pytest.raises(CheckpointError, match=rf"bad\.pt: {message}"):
            trainer.load(bad)
    trainer.load(path)  # the untouched checkpoint resumes


def test_nan_keeps_the_last_good_checkpoint(tmp_path):
    batches = _batches_with_nan("action", 15)
    objective = ReFlowLoss(
        FlowVelocityNet((2, 2), MLPObsEncoder(2, hidden=16, out_dim=8), width=32, depth=1), action_bounds=None
    )
    trainer = Trainer(
        objective,
        batches,
        TrainConfig(train_steps=30, warmup_steps=1),
        log=LogConfig(checkpoint_every=10),
        out_dir=tmp_path,
    )
    with pytest.raises(NonFiniteLossError, match=r"step 14: loss term 'loss_reflow'"):
        trainer.run()
    assert load_checkpoint(tmp_path / "checkpoint.pt")["step"] == 10


def _largest_tensor_offset(path):
    """Byte offset of the middle of the largest tensor record in a torch zip archive."""
    import zipfile

    with zipfile.ZipFile(path) as archive:
        info = max((i for i in archive.infolist() if "/data/" in i.filename), key=lambda i: i.file_size)
    with open(path, "rb") as handle:  # local header: 30 bytes + name + extra field
        handle.seek(info.header_offset + 26)
        name_len, extra_len = (int.from_bytes(handle.read(2), "little") for _ in range(2))
    return info.header_offset + 30 + name_len + extra_len + info.file_size // 2


def test_a_flipped_byte_in_tensor_data_is_an_error(tmp_path):
    _run(tmp_path / "a", steps=10)
    path = tmp_path / "a" / "checkpoint.pt"
    data = bytearray(path.read_bytes())
    data[_largest_tensor_offset(path)] ^= 0x10
    (tmp_path / "flipped.pt").write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match=r"flipped\.pt: the tensor data do not match"):
        load_checkpoint(tmp_path / "flipped.pt")


def test_resume_refuses_non_finite_weights_and_a_step_outside_the_run(tmp_path):
    trainer = _run(tmp_path / "a", steps=10)
    path = tmp_path / "a" / "checkpoint.pt"
    nan = rewritten(
        path, tmp_path / "nan.pt", lambda s: s["ema"]["trunk.output.2.weight"].fill_(float("nan"))
    )
    with pytest.raises(
        CheckpointError, match=r"nan\.pt: ema weight 'trunk\.output\.2\.weight' has non-finite"
    ):
        trainer.load(nan)
    for step in (-5, 10**12):
        bad = rewritten(path, tmp_path / "step.pt", lambda s, v=step: s.update(step=v))
        with pytest.raises(CheckpointError, match=rf"step\.pt: step {step} is not in \[0, 10\]"):
            trainer.load(bad)
    broken = rewritten(path, tmp_path / "rng.pt", lambda s: s["rng"].update(torch=torch.zeros(3)))
    with pytest.raises(CheckpointError, match=r"rng\.pt: malformed scheduler or RNG state"):
        trainer.load(broken)


def test_load_weights_starts_a_fresh_run_from_other_weights(tmp_path):
    source = _run(tmp_path / "a", steps=10)
    net = FlowVelocityNet((2, 2), MLPObsEncoder(2, hidden=16, out_dim=8), width=32, depth=1)
    fresh = Trainer(MeanFlowLoss(net), None, TrainConfig(train_steps=10))
    fresh.load_weights(tmp_path / "a" / "checkpoint.pt")
    assert fresh.step == 0
    for name, value in source.net.state_dict().items():
        torch.testing.assert_close(fresh.net.state_dict()[name], value)
    wider = Trainer(
        ReFlowLoss(FlowVelocityNet((2, 2), MLPObsEncoder(2), width=64, depth=1)),
        None,
        TrainConfig(train_steps=1),
    )
    with pytest.raises(CheckpointError, match="do not fit this network"):
        wider.load_weights(tmp_path / "a" / "checkpoint.pt")


def test_kill_9_during_training_resumes_to_the_same_weights(tmp_path):
    """A real kill -9 (no exception handler runs) mid-training; the resumed run ends where an uninterrupted
    one does, bit for bit, and no temporary file is left behind."""
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    steps, out = 600, tmp_path / "killed"
    script = (
        f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); import test_train; "
        f"test_train._run(__import__('pathlib').Path({str(out)!r}), steps={steps})"
    )
    proc = subprocess.Popen([sys.executable, "-c", script], env={**os.environ, "OMP_NUM_THREADS": "1"})
    deadline = time.monotonic() + 120
    while not (out / "checkpoint.pt").exists() and time.monotonic() < deadline:
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    killed_at = load_checkpoint(out / "checkpoint.pt")["step"]
    assert 0 < killed_at < steps
    resumed = _run(out, steps=steps, resume=True)
    whole = _run(tmp_path / "whole", steps=steps)
    for name, value in whole.net.state_dict().items():
        assert torch.equal(resumed.net.state_dict()[name], value), name
    assert not list(out.glob(".*.tmp"))


def test_bf16_forward_trains_close_to_fp32(tmp_path):
    """precision="bf16" autocasts the forward pass (MeanFlow's hand-written JVP target and dispersion
    included): weights, EMA and checkpoint stay float32, every loss is finite, and the loss curve stays
    within bfloat16's rounding of the float32 one over 40 steps."""
    fp32 = _run(tmp_path / "fp32", dispersion=True)
    bf16 = _run(tmp_path / "bf16", dispersion=True, precision="bf16")
    assert all(p.dtype == torch.float32 for p in bf16.net.parameters())
    state = load_checkpoint(tmp_path / "bf16" / "checkpoint.pt")
    assert all(v.dtype == torch.float32 for v in state["model"].values() if v.is_floating_point())
    reference, low = [v for _, v in _losses(tmp_path / "fp32")], [v for _, v in _losses(tmp_path / "bf16")]
    assert len(low) == len(reference) == 40 and all(math.isfinite(v) for v in low)
    assert low != reference  # the forward pass did run in bfloat16
    for a, b in zip(reference[:10], low[:10], strict=True):  # same weights and batches: rounding only
        assert abs(a - b) <= 0.02 * abs(a)
    late = sum(reference[-10:]) / 10  # later the two runs drift apart as any two float paths do
    assert abs(sum(low[-10:]) / 10 - late) <= 0.15 * late
    assert fp32.step == bf16.step == 40
    with pytest.raises(ValueError, match="precision must be one of"):
        TrainConfig(train_steps=1, precision="fp16")


def test_training_time_is_logged_and_carried_across_a_resume(tmp_path):
    _run(tmp_path, kill_at=25)  # last checkpoint at step 20
    first = load_checkpoint(tmp_path / "checkpoint.pt", required=("train_seconds",))["train_seconds"]
    resumed = _run(tmp_path, resume=True)
    seconds = training_seconds(tmp_path)
    assert sorted(seconds) == list(range(1, 41))
    steps = sorted(seconds)
    assert all(seconds[a] <= seconds[b] for a, b in itertools.pairwise(steps))  # one clock over both runs
    assert 0 < first <= seconds[21] and seconds[40] == pytest.approx(
        resumed.train_seconds, rel=1e-6, abs=1e-3
    )


def test_a_log_resumed_by_a_newer_trainer_gains_the_new_column(tmp_path):
    path = tmp_path / "train_log.csv"
    path.write_text("step,lr,steps_per_s\n1,0.1,10.0\n2,0.1,10.0\n3,0.1,10.0\n")
    log = CSVLog(tmp_path, start_step=2)  # the row past the checkpoint is dropped
    log.append({"step": 3, "lr": 0.1, "steps_per_s": 10.0, "train_s": 0.3})
    rows = read_csv_log(tmp_path)
    assert [r["step"] for r in rows] == ["1", "2", "3"]
    assert [r["train_s"] for r in rows] == ["", "", "0.3"] and rows[2]["steps_per_s"] == "10.0"


def test_optimizer_is_fused_and_takes_the_per_tensor_optimizer_steps():
    objective = _objective()
    trainer = Trainer(
        objective, lambda: None, TrainConfig(train_steps=1, lr=3e-4, warmup_steps=0, min_lr_ratio=1.0)
    )
    assert trainer.optimizer.param_groups[0]["fused"]
    torch.manual_seed(3)
    reference = torch.optim.AdamW(
        [p.detach().clone().requires_grad_() for p in trainer.params], lr=3e-4, weight_decay=0.01
    )
    for _ in range(5):
        grads = [torch.randn_like(p) for p in trainer.params]
        for p, q, g in zip(trainer.params, reference.param_groups[0]["params"], grads, strict=True):
            p.grad, q.grad = g.clone(), g.clone()
        trainer.optimizer.step()
        reference.step()
    for p, q in zip(trainer.params, reference.param_groups[0]["params"], strict=True):
        torch.testing.assert_close(p, q, rtol=1e-6, atol=1e-7)


def test_deferred_nan_guard_raises_at_the_next_log_row_before_anything_is_written(tmp_path):
    """On an accelerator the guard reads the device once per log row / checkpoint, not per step."""
    objective = ReFlowLoss(
        FlowVelocityNet((2, 2), MLPObsEncoder(2, hidden=16, out_dim=8), width=32, depth=1), action_bounds=None
    )
    config = TrainConfig(train_steps=30, warmup_steps=1)
    log = LogConfig(checkpoint_every=10, log_every=5)
    trainer = Trainer(objective, _batches_with_nan("action", 13), config, log=log, out_dir=tmp_path)
    assert not trainer.finite_guard.deferred  # the CPU checks every step
    trainer.finite_guard = FiniteGuard(deferred=True)
    with pytest.raises(NonFiniteLossError, match=r"steps 10-14: a loss term became NaN or inf"):
        trainer.run()
    assert load_checkpoint(tmp_path / "checkpoint.pt")["step"] == 10
    assert max(training_seconds(tmp_path)) == 10  # the row of step 15 was not logged


@pytest.mark.parametrize(("minutes", "saved_steps"), [(None, [20]), (0.0, list(range(1, 21)))])
def test_a_checkpoint_is_also_written_when_its_minutes_are_up(tmp_path, monkeypatch, minutes, saved_steps):
    """``checkpoint_minutes`` adds wall-clock checkpoints to the step ones (0: after every step), and
    leaves what the run computes alone: the last checkpoint equals the one of a run saved by steps only."""
    saved, original = [], Trainer.save
    monkeypatch.setattr(Trainer, "save", lambda self: (saved.append(self.step), original(self))[1])

    def run(out, minutes):
        gen = torch.Generator().manual_seed(0)
        torch.manual_seed(0)
        objective = ReFlowLoss(
            FlowVelocityNet((2, 2), MLPObsEncoder(2, hidden=16, out_dim=8), width=32, depth=1),
            action_bounds=None,
        )
        log = LogConfig(checkpoint_every=1000, checkpoint_minutes=minutes)
        Trainer(
            objective, lambda: _batch(gen), TrainConfig(train_steps=20, warmup_steps=1), log=log, out_dir=out
        ).run()
        return load_checkpoint(out / "checkpoint.pt")

    timed = run(tmp_path / "timed", minutes)
    assert saved == saved_steps
    by_steps = run(tmp_path / "by_steps", None)
    for part in ("model", "ema"):
        for key, tensor in timed[part].items():
            assert torch.equal(tensor, by_steps[part][key]), (part, key)
    with pytest.raises(ValueError, match="checkpoint_minutes"):
        LogConfig(checkpoint_minutes=-1.0)
