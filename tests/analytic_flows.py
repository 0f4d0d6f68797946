"""Closed-form flows for testing objectives and samplers.

Data ``a ~ N(mu(o), sigma^2 I)`` with ``mu(o) = o W`` (``sigma = 0``: a Dirac at ``mu``), noise at
``t = 1``: ``x_t = (1 - t) a + t eps``. The marginal flow is linear-Gaussian,
``x_tau = (1 - tau) mu + s(tau) / s(t) (x_t - (1 - t) mu)`` with ``s(t) = sqrt((1 - t)^2 sigma^2 + t^2)``,
so the exact average velocity is

    u(x, r, t) = -mu + (1 - s(r) / s(t)) / (t - r) (x - (1 - t) mu),   r < t,
    u(x, t, t) = v(x, t) = -mu + s'(t) / s(t) (x - (1 - t) mu).
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase


class GaussianFlowNet(TensorDictModuleBase):
    """Exact ``u(x_t, r, t, o)`` for Gaussian (or Dirac) data as a dm1 velocity network."""

    def __init__(
        self, weight: torch.Tensor, action_shape: tuple[int, int], sigma: float, offset: float = 0.0
    ):
        super().__init__()
        self.in_keys = ["x_t", "r", "t", "observation"]
        self.out_keys = ["velocity"]
        self.register_buffer("weight", weight)
        self.action_shape = action_shape
        self.obs_keys = ["observation"]
        self.sigma = sigma
        self.offset = offset

    def mean(self, observation: torch.Tensor) -> torch.Tensor:
        return (observation.flatten(1) @ self.weight).view(-1, *self.action_shape)

    def _s(self, t):
        return torch.sqrt((1 - t) ** 2 * self.sigma**2 + t**2)

    def exact(self, x, r, t, mu):
        r = r.reshape(-1, 1, 1).to(x.dtype)
        t = t.reshape(-1, 1, 1).to(x.dtype)
        centred = x - (1 - t) * mu
        gap = t - r
        safe_gap = torch.where(gap > 1e-9, gap, torch.ones_like(gap))
        average = (1 - self._s(r) / self._s(t)) / safe_gap
        ds = (-(1 - t) * self.sigma**2 + t) / self._s(t)
        instantaneous = ds / self._s(t)
        return -mu + torch.where(gap > 1e-9, average, instantaneous) * centred

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        mu = self.mean(td.get("observation"))
        td.set("velocity", self.exact(td.get("x_t"), td.get("r"), td.get("t"), mu) + self.offset)
        return td


def gaussian_batch(
    seed: int, batch: int, action_shape=(3, 2), obs_dim=4, sigma: float = 0.5
) -> tuple[GaussianFlowNet, TensorDict]:
    """A float64 exact network and a batch of data drawn from its distribution."""
    gen = torch.Generator().manual_seed(seed)
    weight = torch.randn(obs_dim, action_shape[0] * action_shape[1], generator=gen, dtype=torch.float64) * 0.5
    net = GaussianFlowNet(weight, action_shape, sigma)
    obs = torch.randn(batch, 1, obs_dim, generator=gen, dtype=torch.float64)
    action = net.mean(obs) + sigma * torch.randn(batch, *action_shape, generator=gen, dtype=torch.float64)
    return net, TensorDict({"observation": obs, "action": action}, [batch])
