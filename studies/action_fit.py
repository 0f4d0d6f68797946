"""How closely a policy reproduces its demonstrations: the masked MSE between the chunks it samples for
demonstration observations and the demonstrated chunks, in normalised action units.

``python studies/action_fit.py --checkpoint C --data F [--sampler ddim --nfe 10] [--chunks 256] [--first K]``

``--first K`` scores the first ``K`` actions of each chunk only, so that policies with other chunk lengths
are compared on the same actions (the far end of a long chunk is the hardest to predict).

A fast proxy for how far training got (seconds, no simulation): ``docs/results.md``, "Square: against
Diffusion Policy on the same data", compares MF + Disp with Diffusion Policy on it. The chunks are drawn
with ``--seed`` from every step of every demo of ``F`` (the training file); sampling noise is seeded too.
"""

from __future__ import annotations

import argparse
import json

import torch

from dm1.data import RobomimicDataset
from dm1.train import load_policy


def action_fit(
    checkpoint: str,
    data: str,
    sampler: str | None,
    nfe: int | None,
    chunks: int,
    seed: int,
    first: int | None = None,
) -> dict:
    loaded = load_policy(checkpoint)
    spec, policy = loaded.spec, loaded.policy
    if sampler is not None:
        policy.use_sampler(sampler, nfe)
    elif nfe is not None:
        policy.nfe = nfe
    image_keys = [f"{c}_image" for c in spec.cameras]
    dataset = RobomimicDataset(
        data,
        obs_keys=list(spec.obs_keys) or None,
        image_keys=image_keys,
        chunk_len=spec.chunk_len,
        obs_horizon=spec.obs_horizon,
        normalizer=loaded.normalizer,
    )
    generator = torch.Generator().manual_seed(seed)
    batch = dataset[torch.randperm(len(dataset), generator=generator)[:chunks]]
    torch.manual_seed(seed)
    action = policy.sample(*(batch[key] for key in policy.in_keys))
    steps = slice(None, first)
    mask = batch["action_mask"][:, steps].unsqueeze(-1).to(action.dtype)
    error = (action[:, steps] - batch["action"][:, steps]) ** 2 * mask
    mse = float(error.sum() / (mask.sum() * action.shape[-1]))
    return {
        "checkpoint": checkpoint,
        "sampler": type(policy.sampler).__name__,
        "nfe": policy.nfe,
        "chunks": int(batch.batch_size[0]),
        "seed": seed,
        "masked_mse": mse,
    }


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True)
    p.add_argument(
        "--data", required=True, help="the demonstrations (robomimic HDF5 or LeRobotDataset folder)"
    )
    p.add_argument("--sampler", default=None, help="another sampler of the policy's family (ddim, ddpm...)")
    p.add_argument("--nfe", type=int, default=None)
    p.add_argument("--chunks", type=int, default=256)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--first", type=int, default=None, help="score the first K actions of each chunk only")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    print(
        json.dumps(
            action_fit(args.checkpoint, args.data, args.sampler, args.nfe, args.chunks, args.seed, args.first)
        )
    )


if __name__ == "__main__":
    main()
