"""dm1.eval: Wilson interval, seed convention, evaluate() with a toy policy, JSON, CLI."""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import time

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from tensordict.nn import TensorDictModule
from torch import nn

from dm1.eval import (
    EVAL_SEED_OFFSET,
    EvalSetup,
    EvaluationWorkerError,
    LoadedPolicy,
    NonFiniteActionError,
    eval_base_seed,
    evaluate,
    load_factory,
    load_policy,
    wilson_interval,
    write_json,
)
from dm1.eval.cli import main
from dm1.eval.rollout import roll_out_env
from dm1.nn import PolicySpec
from dm1.recipe.config import EvalConfig
from dm1.train import CheckpointError

REQUIRED_FIELDS = {
    "task",
    "method",
    "nfe",
    "episodes",
    "success_rate",
    "success_ci95",
    "mean_return",
    "mean_length",
    "latency_ms",
}


@pytest.mark.parametrize(
    ("k", "n", "expected"),
    [
        # closed forms at the boundaries: k = 0 gives [0, z^2/(n+z^2)], k = n gives [n/(n+z^2), 1]
        (0, 10, (0.0, 1.96**2 / (10 + 1.96**2))),
        (10, 10, (10 / (10 + 1.96**2), 1.0)),
        (1, 1, (1 / (1 + 1.96**2), 1.0)),
        # published values (e.g. Wikipedia / statsmodels proportion_confint(method="wilson"))
        (5, 10, (0.2366, 0.7634)),
        (45, 50, (0.7864, 0.9565)),
    ],
)
def test_wilson_interval_known_values(k, n, expected):
    lo, hi = wilson_interval(k, n)
    assert lo == pytest.approx(expected[0], abs=1e-4)
    assert hi == pytest.approx(expected[1], abs=1e-4)


@given(st.integers(1, 10_000).flatmap(lambda n: st.tuples(st.integers(0, n), st.just(n))))
def test_wilson_interval_contains_estimate(kn):
    k, n = kn
    lo, hi = wilson_interval(k, n)
    assert 0.0 <= lo <= k / n <= hi <= 1.0


def test_wilson_interval_rejects_bad_counts():
    with pytest.raises(ValueError, match="n must be >= 1"):
        wilson_interval(0, 0)
    with pytest.raises(ValueError, match="k must be in"):
        wilson_interval(3, 2)


@given(st.integers(0, 10**6), st.integers(1, 1000))
def test_eval_seeds_never_below_offset(seed, num_envs):
    base = eval_base_seed(seed, num_envs)
    assert base >= EVAL_SEED_OFFSET == 1_000_000
    # evaluations with different seeds never share an env seed
    assert eval_base_seed(seed + 1, num_envs) >= base + num_envs


def test_eval_seed_rejects_negative():
    with pytest.raises(ValueError, match="must be >= 0"):
        eval_base_seed(-1, 2)


class ToyChunkPolicy(nn.Module):
    """Deterministic chunks [*B, H, 7] (a slow downward push) with a settable NFE attribute."""

    def __init__(self, chunk_len: int = 4) -> None:
        super().__init__()
        self.chunk_len, self.nfe = chunk_len, 1

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        chunk = torch.zeros(*observation.shape[:-2], self.chunk_len, 7)
        chunk[..., 2] = -0.2
        return chunk


class NoisyChunkPolicy(ToyChunkPolicy):
    """The toy chunks plus noise from torch's global generator, like a flow policy's sampling noise."""

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        chunk = super().forward(observation)
        return chunk + 0.3 * torch.randn(chunk.shape)


class ToyModule(TensorDictModule):
    """TensorDictModule exposing ``nfe`` like dm1's policies."""

    def __init__(self, noisy: bool = False) -> None:
        policy = NoisyChunkPolicy() if noisy else ToyChunkPolicy()
        super().__init__(policy, in_keys=["observation"], out_keys=["action"])

    @property
    def nfe(self) -> int:
        return self.module.nfe

    @nfe.setter
    def nfe(self, value: int) -> None:
        self.module.nfe = value


def toy_factory() -> LoadedPolicy:
    return LoadedPolicy(ToyModule(), PolicySpec(4, 7, 19, method="toy", act_steps=2))


def lift_factory() -> LoadedPolicy:
    return LoadedPolicy(ToyModule(), PolicySpec(4, 7, 19, method="toy", task="lift"))


def noisy_lift_factory() -> LoadedPolicy:
    return LoadedPolicy(ToyModule(noisy=True), PolicySpec(4, 7, 19, method="noisy", task="lift", act_steps=2))


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"task": "no_such_task"}, "no_such_task"),
        ({"episodes": 0}, "episodes must be >= 1, got 0"),
        ({"num_envs": 0}, "num_envs must be >= 1, got 0"),
        ({"seed": -1}, "seed must be >= 0, got -1"),
        ({"nfe": 0}, "nfe must be >= 1 or None, got 0"),
        ({"act_steps": 5, "chunk_len": 4}, r"act_steps must be in \[1, chunk_len=4\], got 5"),
        ({"obs": "depth"}, "obs must be one of"),
        ({"deadline_s": 0.0}, "deadline_s must be > 0 seconds or None, got 0.0"),
        (
            {"heartbeat_timeout_s": float("inf")},
            "heartbeat_timeout_s must be finite and > 0 seconds, got inf",
        ),
    ],
)
def test_an_evaluation_setup_refuses_what_it_cannot_run(changes, message):
    with pytest.raises(ValueError, match=message):
        EvalSetup(**{"task": "lift", **changes})


def test_the_setup_of_a_loaded_policy_comes_from_its_spec_and_the_run_changes_only_what_it_names():
    loaded = noisy_lift_factory()
    setup = EvalSetup.for_policy(loaded, episodes=3, seed=4)
    assert (setup.task, setup.method, setup.chunk_len, setup.act_steps) == ("lift", "noisy", 4, 2)
    assert (setup.episodes, setup.seed, setup.obs, setup.cameras, setup.obs_horizon) == (
        3,
        4,
        "low_dim",
        (),
        1,
    )
    assert setup.normalizer is loaded.normalizer and setup.episode_limit == 400  # Lift's robomimic horizon
    assert EvalSetup.for_policy(loaded, act_steps=1, method="other").act_steps == 1
    assert EvalSetup.for_policy(loaded, act_steps=None).act_steps == 2  # None keeps the spec's
    with pytest.raises(
        ValueError, match="task 'can' conflicts with the policy's, which was trained on 'lift'"
    ):
        EvalSetup.for_policy(loaded, "can")
    with pytest.raises(ValueError, match="does not say which task"):
        EvalSetup.for_policy(toy_factory())


def test_evaluate_counts_episodes_and_writes_json(tmp_path):
    policy = ToyModule()
    seen = []
    out = tmp_path / "res.json"
    result = evaluate(
        policy,
        EvalSetup("lift", episodes=3, num_envs=2, nfe=3, seed=1, max_episode_steps=8, method="toy"),
        out=out,
        episode_callback=seen.append,
    )
    assert policy.nfe == 3 and result.nfe == 3
    assert result.episodes == 3 and len(seen) == 3
    # env 0 owns 2 episodes, env 1 one; each runs to the horizon (no success with this policy)
    assert sorted((e.env_index, e.index) for e in seen) == [(0, 0), (0, 1), (1, 0)]
    assert all(e.trajectory.shape == (8,) for e in seen)
    assert result.episode_length == [8, 8, 8] and result.mean_length == 8
    assert result.success_rate == 0.0 and result.success_ci95 == pytest.approx(wilson_interval(0, 3))
    assert result.env_seeds == [EVAL_SEED_OFFSET + 1000, EVAL_SEED_OFFSET + 1001]
    assert result.act_steps == result.chunk_len == 4
    assert result.policy_calls >= 4 and result.latency_ms > 0 and result.env_steps_per_s > 0
    data = json.loads(out.read_text())
    assert REQUIRED_FIELDS <= set(data)
    assert data["success_ci95"] == list(result.success_ci95) and data["task"] == "lift"
    assert not list(tmp_path.glob(".*tmp"))  # the temporary file was renamed


@pytest.mark.parametrize("num_envs", [1, 2])
def test_progress_bar_counts_episodes_and_successes(num_envs, capsys):
    evaluate(
        ToyModule(),
        EvalSetup("lift", episodes=3, num_envs=num_envs, max_episode_steps=6, method="toy"),
        progress=True,
    )
    err = capsys.readouterr().err
    assert "eval lift toy nfe=1" in err and "3/3" in err and "success=0/3" in err and "steps_s=" in err
    calls = []
    evaluate(
        ToyModule(),
        EvalSetup("lift", episodes=3, num_envs=num_envs, max_episode_steps=6),
        progress=lambda env, successes, frames: calls.append((env, list(successes), frames)),
    )
    assert not capsys.readouterr().err  # a callable instead of the bar: called, nothing printed
    assert sum(len(s) for _, s, _ in calls) == 3 and {env for env, _, _ in calls} == set(range(num_envs))
    assert all(frames > 0 for _, _, frames in calls)


def test_workers_match_single_env_rollouts():
    """num_envs=2 (one worker process per env) gives, env by env, the episodes of that env's seed rolled
    out alone in-process, and the callback sees every counted episode in env then episode order."""
    seen = []
    result = evaluate(
        ToyModule(),
        EvalSetup("lift", episodes=3, num_envs=2, seed=2, max_episode_steps=6, act_steps=2),
        episode_callback=seen.append,
    )
    assert [(e.env_index, e.index) for e in seen] == [(0, 0), (0, 1), (1, 0)]
    setup = EvalSetup("lift", max_episode_steps=6, act_steps=2)
    alone = [
        e
        for i, (env_seed, quota) in enumerate(zip(result.env_seeds, [2, 1], strict=True))
        for e in roll_out_env(ToyModule(), setup, i, env_seed, quota, keep_trajectories=True).episodes
    ]
    assert result.episode_success == [e.success for e in alone]
    assert result.episode_length == [e.length for e in alone]
    assert result.episode_return == [e.return_ for e in alone]
    for worker, single in zip(seen, alone, strict=True):
        for key in ["action", ("next", "observation")]:
            torch.testing.assert_close(worker.trajectory[key], single.trajectory[key], rtol=0, atol=0)
    # the seeds matter: the two envs start from different scenes
    assert not torch.equal(seen[0].trajectory["observation"][0], seen[2].trajectory["observation"][0])
    # env 0 of a 2-env evaluation is env 0 of a 1-env evaluation with the same seed
    one = evaluate(
        ToyModule(), EvalSetup("lift", episodes=2, num_envs=1, seed=2, max_episode_steps=6, act_steps=2)
    )
    assert one.episode_return == result.episode_return[:2] and one.env_seeds == result.env_seeds[:1]


def test_the_same_evaluation_gives_the_same_episodes():
    """The policy's sampling noise is seeded per env from the evaluation seed (caller's RNG untouched)."""

    def actions(seed):
        seen = []
        evaluate(
            ToyModule(noisy=True),
            EvalSetup("lift", episodes=2, seed=seed, max_episode_steps=5),
            episode_callback=seen.append,
        )
        return torch.cat([e.trajectory["action"] for e in seen])

    state = torch.get_rng_state()
    first = actions(3)
    assert torch.equal(torch.get_rng_state(), state)
    torch.rand(7)  # whatever the caller drew in between
    torch.testing.assert_close(actions(3), first, rtol=0, atol=0)
    assert not torch.equal(actions(4), first)


class _SignalWorkerOnItsFirstEpisodes:
    """An ``on_episodes`` progress callback that sends ``sig`` to worker ``env_index`` when that worker
    reports its first counted episodes: it is then past its start-up, collecting."""

    def __init__(self, sig: int, env_index: int) -> None:
        self.sig, self.env_index, self.sent = sig, env_index, False

    def __call__(self, env_index: int, successes, frames: int) -> None:
        if env_index == self.env_index and not self.sent:
            (worker,) = [p for p in mp.active_children() if p.name == f"dm1-eval-env{env_index}"]
            os.kill(worker.pid, self.sig)
            self.sent = True


@pytest.mark.parametrize(
    ("sig", "message"),
    [
        (signal.SIGSTOP, r"env 1 \(seed 1001001\) sent nothing for \d+ s"),
        (signal.SIGKILL, r"env 1 \(seed 1001001\) exited with code -9"),
    ],
    ids=["stopped", "killed"],
)
def test_a_stopped_or_killed_worker_ends_the_evaluation_with_an_error(sig, message, monkeypatch):
    """Never a hang, never a rate from fewer episodes: an error naming the env and its seed."""
    import dm1.eval.workers

    monkeypatch.setattr(dm1.eval.workers, "HEARTBEAT_S", 1.0)
    signal_env1 = _SignalWorkerOnItsFirstEpisodes(sig, env_index=1)
    setup = EvalSetup("lift", episodes=40, num_envs=2, seed=1, max_episode_steps=200, heartbeat_timeout_s=20)
    tic = time.monotonic()
    with pytest.raises(EvaluationWorkerError, match=message):
        dm1.eval.workers.roll_out_in_workers(
            ToyModule(), setup, [1001000, 1001001], [20, 20], False, on_episodes=signal_env1
        )
    # the bound tells an ended evaluation from a hung one, not a speed: 142 s were seen with 5 other jobs
    # sharing the 2 cores, where the workers' start-up alone takes a minute
    assert signal_env1.sent and time.monotonic() - tic < 300
    assert not [p for p in mp.active_children() if p.name.startswith("dm1-eval-env")]


class _Silent:
    """A worker process as ``_gather`` sees one: alive (no exit code), sending nothing."""

    exitcode = None


def test_a_starting_worker_has_the_start_up_allowance_and_a_started_one_the_heartbeat_timeout(monkeypatch):
    """Spawning and importing torch can take longer than the heartbeat timeout on a loaded machine: the
    silence clock starts at a worker's first message, and before it the limit is ``START_TIMEOUT_S``."""
    import queue

    import dm1.eval.workers as workers

    monkeypatch.setattr(workers, "POLL_S", 0.01)
    monkeypatch.setattr(workers, "START_TIMEOUT_S", 0.5)

    def gather(messages):
        results = queue.Queue()
        for message in messages:
            results.put(message)
        tic = time.monotonic()
        with pytest.raises(EvaluationWorkerError) as error:
            workers._gather(results, [_Silent(), _Silent()], [0, 1], [10, 11], [], None, 0.1, None)
        return str(error.value), time.monotonic() - tic

    text, waited = gather([])  # neither has started: the start-up allowance, not the 0.1 s timeout
    assert "env 0 (seed 10) sent nothing in the 0.5 s since it was started" in text and waited >= 0.5
    text, waited = gather([("alive", 0, None)])  # env 0 started, then fell silent: 0.1 s
    assert "env 0 (seed 10) sent nothing for 0 s (stopped or hung)" in text and waited < 0.5


class _Backlog:
    """A results queue as a parent finds it after being off the CPU: env 0 and env 1 said they were
    alive, then the parent was away ``stall_s`` (of its own clock, ``self.now``) inside its wait while
    both spoke again, then env 0 failed."""

    def __init__(self, stall_s: float):
        self.stall_s, self.calls, self.now = stall_s, 0, 0.0
        self.waiting = [("alive", 0, None), ("alive", 1, None)]

    def monotonic(self) -> float:
        return self.now

    def get(self, timeout):
        self.calls += 1
        if self.calls == 3:  # both workers' heartbeats queue up while the parent is away
            self.now += self.stall_s
            self.waiting = [("alive", 0, None), ("alive", 1, None), ("error", 0, "boom")]
        return self.get_nowait()

    def get_nowait(self):
        import queue

        if not self.waiting:
            raise queue.Empty
        return self.waiting.pop(0)

    def empty(self):
        return not self.waiting


def test_a_parent_back_from_a_stall_reads_every_waiting_heartbeat_before_judging_silence(monkeypatch):
    """Two worker tests once failed on a loaded machine with "env 0 sent nothing for 64 s". One way to
    get there, found by reading: a parent back from a stall read one queued message per poll and judged
    the other workers' silence from the times of their older messages. Every waiting message is now read
    first, so only the real error is reported (the old loop reports "env 1 sent nothing")."""
    import dm1.eval.workers as workers

    backlog = _Backlog(stall_s=30.0)
    monkeypatch.setattr(workers, "time", backlog)  # the parent's clock: the stall, and nothing else
    with pytest.raises(EvaluationWorkerError) as error:
        workers._gather(backlog, [_Silent(), _Silent()], [0, 1], [10, 11], [], None, 20.0, None)
    assert "env 0 (seed 10) failed:\nboom" in str(error.value)


def test_deadline_ends_an_in_process_evaluation():
    with pytest.raises(TimeoutError, match=r"env 0 \(seed 1001000\) counted 0 of 5 episodes"):
        evaluate(ToyModule(), EvalSetup("lift", episodes=5, seed=1, max_episode_steps=400, deadline_s=0.5))


def test_workers_reject_unpicklable_policy():
    policy = ToyModule()
    policy.module.hook = lambda x: x
    with pytest.raises(TypeError, match="must be picklable"):
        evaluate(policy, EvalSetup("lift", episodes=2, num_envs=2, max_episode_steps=4))


def test_evaluate_reports_success(monkeypatch):
    """With success forced at the 3rd step, episodes end there with return 1."""
    from dm1.envs import robosuite_gym

    step = robosuite_gym.RobosuiteGymEnv.step

    def step_with_success(self, action):
        obs, _, _, truncated, _ = step(self, action)
        success = self.robosuite_env.timestep >= 3
        return (
            obs,
            float(success),
            success,
            truncated and not success,
            {"success": torch.tensor([success]).numpy()},
        )

    monkeypatch.setattr(robosuite_gym.RobosuiteGymEnv, "step", step_with_success)
    result = evaluate(
        ToyModule(), EvalSetup("lift", episodes=2, num_envs=1, max_episode_steps=8, act_steps=1)
    )
    assert result.success_rate == 1.0 and result.mean_return == 1.0 and result.episode_length == [3, 3]
    # act_steps=1: one call per step; the collector runs whole batches of min(horizon, 50) = 8 steps
    assert result.policy_calls == 8


def test_evaluate_rejects_nfe_without_attribute():
    plain = TensorDictModule(ToyChunkPolicy(), in_keys=["observation"], out_keys=["action"])
    del plain.module.nfe
    with pytest.raises(ValueError, match="has no 'nfe' attribute"):
        evaluate(plain, EvalSetup("lift", episodes=1, nfe=2, max_episode_steps=4))


def test_write_json_is_atomic_replace(tmp_path):
    path = tmp_path / "sub" / "r.json"
    write_json({"a": 1}, path)
    write_json({"a": 2}, path)
    assert json.loads(path.read_text()) == {"a": 2}
    assert [p.name for p in path.parent.iterdir()] == ["r.json"]


def test_cli_with_policy_factory(tmp_path, capsys):
    out = tmp_path / "cli.json"
    args = ["--policy", f"{__name__}:toy_factory", "--task", "lift", "--episodes", "1", "--nfe", "2"]
    data = main([*args, "--max-episode-steps", "4", "--out", str(out)])
    assert json.loads(out.read_text()) == json.loads(json.dumps(data))
    assert data["method"] == "toy" and data["nfe"] == 2 and data["act_steps"] == 2
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["episodes"] == 1
    assert data["seed"] == EvalConfig().eval_seed  # no --seed: the recipes' evaluation scenes


def test_cli_without_out_writes_to_a_default_place_that_it_prints(tmp_path, capsys, monkeypatch):
    """No ``--out``: the result goes under runs/eval/ with a name made of the policy, NFE, seed and
    episodes, the summary line names it, and the MCAP logs go beside it."""
    from dm1.eval.cli import DEFAULT_OUT_DIR, default_out

    monkeypatch.chdir(tmp_path)
    args = ["--policy", f"{__name__}:toy_factory", "--task", "lift", "--episodes", "1", "--nfe", "2"]
    data = main([*args, "--max-episode-steps", "4", "--mcap", "1"])
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    out = DEFAULT_OUT_DIR / f"{__name__.replace('.', '_')}_toy_factory_nfe2_seed100_1ep.json"
    assert printed["out"] == str(out) and printed["episodes"] == data["episodes"] == 1
    assert json.loads((tmp_path / out).read_text()) == json.loads(json.dumps(data))
    assert len(list((tmp_path / out.with_name(f"{out.stem}_mcap")).glob("*.mcap"))) == 1
    setup = EvalSetup("lift", episodes=50, seed=7, sampler="ddim")
    assert default_out("runs/dp/square_1x/checkpoint.pt", "checkpoint", setup, 10) == (
        DEFAULT_OUT_DIR / "square_1x_nfe10_ddim_seed7_50ep.json"
    )
    assert default_out("zoo/square_mf_disp.pt", "checkpoint", EvalSetup("lift"), 1).name == (
        "square_mf_disp_nfe1_seed100_50ep.json"
    )


def test_cli_task_comes_from_the_policy(tmp_path, capsys):
    out = ["--episodes", "1", "--max-episode-steps", "3", "--out", str(tmp_path / "o.json")]
    assert main(["--policy", f"{__name__}:lift_factory", *out])["task"] == "lift"
    with pytest.raises(SystemExit) as err:
        main(["--policy", f"{__name__}:lift_factory", "--task", "can", *out])
    assert err.value.code == 2 and "task 'can' conflicts with" in capsys.readouterr().err
    with pytest.raises(SystemExit) as err:
        main(["--policy", f"{__name__}:toy_factory", *out])  # a policy that does not know its task
    assert err.value.code == 2 and "does not say which task" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--task", "lfit"], "unknown task 'lfit' (did you mean 'lift'?)"),
        (["--episodes", "0"], "--episodes: must be >= 1, got 0"),
        (["--nfe", "0"], "--nfe: must be >= 1 or None, got 0"),
        (["--seed", "-1"], "--seed: must be >= 0, got -1"),
        (["--num-envs", "two"], "--num-envs: expected an integer, got 'two'"),
        (["--heartbeat-timeout", "0"], "--heartbeat-timeout: must be finite and > 0 seconds, got 0.0"),
    ],
)
def test_cli_bad_arguments_are_usage_errors(tmp_path, capsys, argv, message):
    with pytest.raises(SystemExit) as err:
        main(["--checkpoint", str(tmp_path / "never_read.pt"), *argv, "--out", str(tmp_path / "o.json")])
    assert err.value.code == 2 and message in capsys.readouterr().err


def test_cli_refuses_a_folder_as_out_before_reading_the_checkpoint(tmp_path, capsys):
    with pytest.raises(SystemExit) as err:
        main(["--checkpoint", str(tmp_path / "never_read.pt"), "--out", str(tmp_path)])
    assert err.value.code == 2 and f"--out: {tmp_path} is a folder" in capsys.readouterr().err


def test_cli_checkpoint_hook_and_factory_errors(tmp_path):
    with pytest.raises(CheckpointError, match=r"x\.pt: no such checkpoint"):
        load_policy(tmp_path / "x.pt")
    with pytest.raises(ValueError, match=r"package\.module:factory"):
        load_factory("no_colon")


def test_cli_answers_a_missing_text_or_hdf5_checkpoint_in_one_line(tmp_path, capsys):
    import h5py

    (tmp_path / "notes.txt").write_text("not a checkpoint\n")
    with h5py.File(tmp_path / "demos.hdf5", "w") as file:
        file.create_group("data")
    cases = {
        "missing.pt": "missing.pt: no such checkpoint file",
        "notes.txt": "notes.txt: a text file, not a checkpoint",
        "demos.hdf5": "demos.hdf5: an HDF5 file (a dataset",
    }
    blocker = tmp_path / "blocker"
    blocker.write_text("")
    with pytest.raises(SystemExit) as err:  # refused before the policy is even read
        main(["--checkpoint", str(tmp_path / "missing.pt"), "--out", str(blocker / "o.json")])
    printed = capsys.readouterr().err
    assert err.value.code == 2 and "cannot write the --out result there" in printed
    for name, message in cases.items():
        with pytest.raises(SystemExit) as err:
            main(["--checkpoint", str(tmp_path / name), "--task", "lift", "--out", str(tmp_path / "o.json")])
        printed = capsys.readouterr().err
        assert err.value.code == 2 and printed.startswith("dm1-eval: error: ") and message in printed
        assert len(printed.strip().splitlines()) == 1 and "weights_only" not in printed


def test_module_entry_point_help():
    proc = subprocess.run(
        [sys.executable, "-m", "dm1.eval", "--help"], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0 and "--checkpoint" in proc.stdout and "--policy" in proc.stdout


class NaNAfterChunkPolicy(ToyChunkPolicy):
    """The toy chunks until the control step reaches ``after``, then a NaN in every chunk."""

    def __init__(self, after: int) -> None:
        super().__init__()
        self.after = after

    def forward(self, observation: torch.Tensor, step_count: torch.Tensor) -> torch.Tensor:
        chunk = super().forward(observation)
        if int(step_count.reshape(-1)[0]) >= self.after:
            chunk[..., 0] = float("nan")
        return chunk


@pytest.mark.parametrize("num_envs", [1, 2])
def test_a_nan_action_stops_the_evaluation_naming_the_step(tmp_path, num_envs):
    policy = TensorDictModule(NaNAfterChunkPolicy(after=6), ["observation", "step_count"], ["action"])
    out = tmp_path / "res.json"
    with pytest.raises((NonFiniteActionError, EvaluationWorkerError)) as err:
        evaluate(policy, EvalSetup("lift", episodes=2, num_envs=num_envs, max_episode_steps=12), out=out)
    message = str(err.value)
    assert "non-finite" in message and "control step 8" in message and "episode 0" in message
    assert not out.exists()  # no result over NaN actions
