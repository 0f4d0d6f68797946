"""How well a trained network fits its demonstrations: the MeanFlow residual at a fixed interval and
the sample error of a policy.

:func:`meanflow_residual` is the MeanFlow training residual at a fixed interval ``(r, t)`` (e.g. the
one-step query ``(0, 1)``, which training draws only near its corner); :func:`sample_error` is the mean
squared distance of a policy's samples to the demonstrated chunks of the same observations;
:func:`demo_batch` is the batch both read.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from dm1.losses.meanflow import meanflow_target
from dm1.paths import conditional_velocity, interpolate

__all__ = ["demo_batch", "meanflow_residual", "sample_error"]


def demo_batch(trained, path, split: str | None = None, max_samples: int = 2048) -> TensorDictBase:
    """Up to ``max_samples`` chunks, evenly spaced over the demonstrations in ``path`` (the ``split``
    mask, or every demo), shaped for a :class:`~dm1.train.LoadedPolicy` (its observation keys and
    cameras) and normalised with its statistics: a batch as :meth:`dm1.data.RobomimicDataset.__getitem__`
    gives it."""
    from dm1.data import RobomimicDataset
    from dm1.envs.robosuite_gym import image_key

    spec = trained.spec
    dataset = RobomimicDataset(
        path,
        obs_keys=spec.obs_keys or None,
        image_keys=[image_key(camera) for camera in spec.cameras],
        chunk_len=spec.chunk_len,
        obs_horizon=spec.obs_horizon,
        split=split,
        normalizer=trained.normalizer,
    )
    return dataset[torch.linspace(0, len(dataset) - 1, min(max_samples, len(dataset))).long()]


def meanflow_residual(net, batch: TensorDictBase, r: float, t: float, seed: int = 0) -> float:
    """Mean squared MeanFlow residual ``|u(x_t, r, t) - sg(v - (t - r) du/dt)|^2`` per action entry.

    ``batch`` holds the network's observation keys and ``action`` ``[B, H, A]`` (normalised); ``x_t``
    interpolates it with seeded noise at time ``t``. At ``r = t`` this is the flow-matching error; at
    ``(r, t) = (0, 1)`` it is how far the one-step query is from satisfying the MeanFlow identity.
    """
    action = batch.get("action")
    b = action.shape[0]
    noise = torch.randn(action.shape, generator=torch.Generator().manual_seed(seed), dtype=action.dtype)
    rr, tt = torch.full((b,), float(r)), torch.full((b,), float(t))
    x_t = interpolate(action, noise, tt)
    td = batch.select(*net.obs_keys).copy()

    def velocity(x, r_, t_):
        return net(td.copy().update({"x_t": x, "r": r_, "t": t_})).get("velocity")

    was_training = net.training
    try:
        net.eval()
        u, target = meanflow_target(velocity, x_t, rr, tt, conditional_velocity(action, noise))
    finally:
        net.train(was_training)
    return float((u.detach() - target).pow(2).mean())


@torch.no_grad()
def sample_error(policy, batch: TensorDictBase, nfe: int = 1, seed: int = 0) -> float:
    """Mean squared distance (per action entry, normalised units) between ``policy``'s chunks at ``nfe``
    NFE and the demonstrated ``action`` chunks of the same observations in ``batch`` (padded steps,
    ``action_mask`` False, excluded). For multimodal data even the data distribution scores above 0."""
    policy.nfe = nfe
    policy.generator = torch.Generator().manual_seed(seed)
    was_training = policy.training
    try:
        policy.eval()
        sampled = policy(batch.select(*policy.in_keys).copy()).get(policy.out_keys[0])
    finally:
        policy.train(was_training)
    err = (sampled - batch.get("action")).pow(2).mean(-1)
    mask = batch.get("action_mask", None)
    return float(err[mask].mean() if mask is not None else err.mean())
