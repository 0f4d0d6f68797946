"""PPO's critic for a fine-tuned dm1 policy: the value of an observation history, a small MLP.

It reads the low-dim ``"observation"`` ``[*B, T_obs, obs_dim]`` (normalised, as the policy sees it),
flattened, and writes ``"state_value"`` ``[*B, 1]`` (torchrl's key for ``ClipPPOLoss`` and ``GAE``).
For an image policy it sees the proprioception only.
"""

from __future__ import annotations

from tensordict.nn import TensorDictModule
from torch import nn

from dm1.nn import PolicySpec

__all__ = ["value_network"]


def value_network(spec: PolicySpec, hidden: int = 256, depth: int = 2) -> TensorDictModule:
    """``"observation"`` -> ``"state_value"``: ``depth`` hidden layers of ``hidden`` units with Mish, the
    output layer started at zero (a constant value at the start, so the first advantages are the returns)."""
    if hidden < 1 or depth < 1:
        raise ValueError(f"the critic needs hidden >= 1 and depth >= 1, got {hidden} and {depth}")
    layers: list[nn.Module] = [nn.Flatten(-2)]
    width = spec.obs_horizon * spec.obs_dim
    for _ in range(depth):
        layers += [nn.Linear(width, hidden), nn.Mish()]
        width = hidden
    output = nn.Linear(width, 1)
    nn.init.zeros_(output.weight)
    nn.init.zeros_(output.bias)
    return TensorDictModule(nn.Sequential(*layers, output), ["observation"], ["state_value"])
