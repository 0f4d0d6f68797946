"""A policy in another process: the wire format, the reference server, and servers that break the
protocol (exit, hang, wrong shape, not JSON, a bad contract), each one line and exit 3, no result."""

from __future__ import annotations

import json
import sys
import textwrap

import numpy as np
import pytest
import torch

from dm1.eval.cli import main as eval_main
from dm1.eval.remote import decode_array, encode_array
from tiny_recipe import TINY

PY = sys.executable

#: a fake server: Lift's contract, zero actions; its first argument says how it misbehaves, and every
#: act's reset flags are appended to the file of its second
FAKE_SERVER = textwrap.dedent(
    """
    import base64, json, sys, time
    import numpy as np
    mode, log = sys.argv[1], sys.argv[2]
    spec = {"task": "lift", "chunk_len": 4, "action_dim": 7, "obs_dim": 19, "method": "fake"}
    if mode == "bad_spec":
        spec["chunk_len"] = 0
    for line in sys.stdin:
        message = json.loads(line)
        if message["type"] == "close":
            break
        if message["type"] == "hello":
            print(json.dumps({"type": "hello", "protocol": 1, "spec": spec}), flush=True)
            continue
        with open(log, "a") as f:
            f.write(json.dumps({"reset": message["reset"], "shape": message["observation"]["observation"]["shape"]}) + "\\n")
        if mode == "exit":
            sys.exit(7)
        if mode == "hang":
            time.sleep(60)
        if mode == "not_json":
            print("oops", flush=True)
            continue
        rows = len(message["reset"])
        shape = [rows, 4, 6] if mode == "wrong_shape" else [rows, 4, 7]
        data = base64.b64encode(np.zeros(shape, "<f4").tobytes()).decode()
        print(json.dumps({"type": "action", "action": {"dtype": "float32", "shape": shape, "data": data}}), flush=True)
    """
)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    from dm1.recipe import demonstrations, load_dataset, train_policy

    root = tmp_path_factory.mktemp("remote")
    train_policy(TINY, load_dataset(TINY, demonstrations(TINY, root / "data")), root / "run", progress=False)
    (root / "fake_server.py").write_text(FAKE_SERVER)
    return root


def test_arrays_cross_the_wire_exactly_and_malformed_ones_are_named():
    for array in (torch.randn(2, 3, 4), torch.randint(0, 255, (1, 3, 8, 8), dtype=torch.uint8)):
        back = decode_array(json.loads(json.dumps(encode_array(array))), "x")
        assert back.dtype == array.numpy().dtype and np.array_equal(back, array.numpy())
    good = encode_array(np.zeros((2, 2), np.float32))
    for bad, match in [
        ({**good, "shape": [3, 2]}, "bytes do not hold"),
        ({**good, "dtype": "int64"}, "dtype 'int64'"),
        ({**good, "data": "%%%"}, "not base64"),
        ([1, 2], "must be an array object"),
    ]:
        with pytest.raises(ValueError, match=match):
            decode_array(bad, "the action")
    with pytest.raises(TypeError, match="float32 and uint8"):
        encode_array(np.zeros(2, np.float64))


def test_the_reference_server_evaluates_a_checkpoint_like_the_checkpoint_itself(tiny_run, tmp_path):
    checkpoint = tiny_run / "run" / "checkpoint.pt"
    common = ["--episodes", "2", "--max-episode-steps", "12", "--seed", "3", "--quiet"]
    remote = eval_main(
        [
            "--policy-command",
            f"{PY} -m dm1.eval.serve --checkpoint {checkpoint}",
            *common,
            "--out",
            str(tmp_path / "remote.json"),
        ]
    )
    local = eval_main(["--checkpoint", str(checkpoint), *common, "--out", str(tmp_path / "local.json")])
    for key in ("task", "episodes", "chunk_len", "env_seeds", "max_episode_steps", "obs"):
        assert remote[key] == local[key], key
    assert remote["method"] == local["method"] == "mf_disp" and remote["sampler"] is None
    assert json.loads((tmp_path / "remote.json").read_text())["episodes"] == 2


def test_reset_flags_mark_each_episodes_first_call_and_envs_in_workers_get_their_own_server(
    tiny_run, tmp_path
):
    log = tmp_path / "acts.jsonl"
    result = eval_main(
        [
            "--policy-command",
            f"{PY} {tiny_run / 'fake_server.py'} ok {log}",
            "--episodes",
            "2",
            "--max-episode-steps",
            "8",
            "--out",
            str(tmp_path / "r.json"),
            "--quiet",
        ]
    )
    calls = [json.loads(line) for line in log.read_text().splitlines()]
    assert result["episodes"] == 2 and result["method"] == "fake" and result["success_rate"] == 0.0
    # 8 steps = 2 chunks of 4 per episode (after the collector's start-up call, itself a reset)
    assert [c["reset"] for c in calls][-4:] == [[True], [False], [True], [False]]
    assert calls[0]["shape"] == [1, 1, 19]
    log.unlink()
    eval_main(
        [
            "--policy-command",
            f"{PY} {tiny_run / 'fake_server.py'} ok {log}",
            "--episodes",
            "2",
            "--num-envs",
            "2",
            "--max-episode-steps",
            "4",
            "--out",
            str(tmp_path / "r2.json"),
            "--quiet",
        ]
    )
    assert sum(c["reset"] == [True] for c in map(json.loads, log.read_text().splitlines())) >= 2


@pytest.mark.parametrize(
    "mode, match",
    [
        ("exit", "it exited \\(status 7\\) before answering 'act'"),
        ("hang", "no answer to 'act' within 3 s"),
        ("wrong_shape", "an action of shape \\[1, 4, 6\\] \\(float32\\), expected \\[1, 4, 7\\]"),
        ("not_json", "a line that is not JSON: 'oops"),
        ("bad_spec", "its spec is not a dm1 contract: PolicySpec.chunk_len must be an integer >= 1"),
    ],
)
def test_a_server_that_breaks_the_protocol_is_one_line_and_exit_3(tiny_run, tmp_path, capsys, mode, match):
    out = tmp_path / "r.json"
    argv = [
        "--policy-command",
        f"{PY} {tiny_run / 'fake_server.py'} {mode} {tmp_path / 'log'}",
        "--episodes",
        "2",
        "--max-episode-steps",
        "8",
        "--policy-timeout",
        "3",
        "--out",
        str(out),
        "--quiet",
    ]
    with pytest.raises(SystemExit) as exit_info:
        eval_main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert exit_info.value.code == 3 and not out.exists()
    assert len([line for line in err if line.startswith("dm1-eval")]) == 1
    assert __import__("re").search(match, err[-1]), err[-1]


def test_a_command_that_does_not_start_is_named(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        eval_main(["--policy-command", "/nonexistent/server --x", "--out", str(tmp_path / "r.json")])
    assert exit_info.value.code == 3 and "did not start" in capsys.readouterr().err
