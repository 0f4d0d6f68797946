"""LeRobot's own Diffusion Policy, served over dm1's policy-process protocol (``docs/envs.md``).

Run by ``dm1.eval`` in this folder's environment (``./setup.sh``), not dm1's:

    python -m dm1.eval --task square --seed 7 --episodes 50 --num-envs 2 --out runs/lerobot_dp/eval.json \\
        --policy-command "benchmarks/peers/lerobot/.venv/bin/python benchmarks/peers/lerobot/serve_lerobot_dp.py \\
            --checkpoint runs/lerobot_dp/square/checkpoints/last/pretrained_model"

LeRobot's code does everything that touches the policy: ``DiffusionPolicy.from_pretrained`` loads the
weights and config ``lerobot-train`` wrote, the checkpoint's own preprocessor normalises the observations
and its postprocessor unnormalises the actions, and ``DiffusionModel.generate_actions`` samples (its
noise scheduler, ``num_inference_steps`` of its config: DDPM over all 100 levels by default) and cuts the
``n_action_steps`` actions that start at the current step. What this file does: it splits dm1's raw
observation history ``[B, n_obs_steps, obs_dim]`` (the task's keys in order: the arm's end effector and
gripper, then ``object``) into LeRobot's ``observation.state`` (the first ``state_dim`` features, as
dm1's export wrote them) and ``observation.environment_state`` (the rest), and it draws the initial
noise from the per-row seed dm1 sends, so that an evaluation is reproducible. dm1 holds the observation
history, so LeRobot's own observation queue (``select_action``) is not used.
"""

from __future__ import annotations

import argparse
import base64
import json
import sys

import numpy as np
import torch
from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
from lerobot.policies.factory import make_pre_post_processors

STATE, ENV_STATE = "observation.state", "observation.environment_state"


def encode(x: np.ndarray) -> dict:
    x = np.ascontiguousarray(x, dtype="<f4")
    return {"dtype": "float32", "shape": list(x.shape), "data": base64.b64encode(x.tobytes()).decode()}


def decode(m: dict) -> np.ndarray:
    dtype = {"float32": "<f4", "uint8": "u1"}[m["dtype"]]
    return np.frombuffer(base64.b64decode(m["data"]), dtype=dtype).reshape(m["shape"])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, help="a pretrained_model folder written by lerobot-train")
    p.add_argument("--task", default="square", help="the dm1 task it was trained on")
    p.add_argument(
        "--obs-keys",
        nargs="+",
        default=["robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object"],
    )
    p.add_argument(
        "--inference-steps", type=int, default=None, help="denoising steps (default: the config's)"
    )
    args = p.parse_args()
    replies, sys.stdout = sys.stdout, sys.stderr  # LeRobot prints to stdout; the protocol owns it
    torch.set_num_threads(1)
    policy = DiffusionPolicy.from_pretrained(args.checkpoint)
    policy.eval()
    if args.inference_steps is not None:
        policy.diffusion.num_inference_steps = args.inference_steps
    pre, post = make_pre_post_processors(policy.config, pretrained_path=args.checkpoint)
    config = policy.config
    state_dim = config.input_features[STATE].shape[0]
    env_dim = config.input_features[ENV_STATE].shape[0] if ENV_STATE in config.input_features else 0
    action_dim = config.output_features["action"].shape[0]
    spec = {
        "task": args.task,
        "chunk_len": config.n_action_steps,
        "action_dim": action_dim,
        "obs_dim": state_dim + env_dim,
        "obs_horizon": config.n_obs_steps,
        "obs_keys": args.obs_keys,
        "act_steps": config.n_action_steps,
        "method": "lerobot_dp",
    }
    generator = torch.Generator()
    for line in sys.stdin:
        message = json.loads(line)
        if message["type"] == "hello":
            reply = {"type": "hello", "protocol": 1, "spec": spec}
        elif message["type"] == "act":
            obs = torch.from_numpy(decode(message["observation"]["observation"]).copy())
            batch = {STATE: obs[..., :state_dim]}
            if env_dim:
                batch[ENV_STATE] = obs[..., state_dim:]
            batch = pre(batch)
            noise = torch.cat(
                [
                    torch.randn(1, config.horizon, action_dim, generator=generator.manual_seed(int(seed)))
                    for seed in message["seed"]
                ]
            )
            with torch.no_grad():
                actions = policy.diffusion.generate_actions(batch, noise=noise)
            reply = {"type": "action", "action": encode(post(actions).numpy())}
        else:
            return
        print(json.dumps(reply), file=replies, flush=True)


if __name__ == "__main__":
    main()
