"""Condition encoders for low-dim observations: ``observation [B, T_obs, obs_dim] -> [B, out_dim]``."""

from __future__ import annotations

from tensordict.utils import NestedKey
from torch import Tensor, nn

from dm1.nn.mlp import make_activation

__all__ = ["FlatObsEncoder", "MLPObsEncoder"]


def _check_shape(key: NestedKey, observation: Tensor, obs_shape: tuple[int, int]) -> None:
    if tuple(observation.shape[-2:]) != obs_shape:
        raise ValueError(
            f"{key!r} must have shape [B, {obs_shape[0]}, {obs_shape[1]}] "
            f"(batch, obs_horizon, obs_dim), got {tuple(observation.shape)}"
        )


class FlatObsEncoder(nn.Module):
    """The flattened observation history itself (no parameters): the trunk sees the normalised features.

    Args, attributes: as :class:`MLPObsEncoder`; ``out_dim = obs_horizon * obs_dim``.
    """

    def __init__(self, obs_dim: int, obs_horizon: int = 1, key: NestedKey = "observation") -> None:
        super().__init__()
        self.in_keys = [key]
        self.obs_shape = (obs_horizon, obs_dim)
        self.out_dim = obs_horizon * obs_dim

    def forward(self, observation: Tensor) -> Tensor:
        _check_shape(self.in_keys[0], observation, self.obs_shape)
        return observation.flatten(-2)


class MLPObsEncoder(nn.Module):
    """Flattened observation history through an MLP ``Linear -> act -> Linear``.

    Args:
        obs_dim: features per observation step.
        obs_horizon: history length ``T_obs``. Defaults to ``1``.
        hidden: hidden width. Defaults to ``128``.
        out_dim: condition size. Defaults to ``64``.
        key: TensorDict key of the observation. Defaults to ``"observation"``.
        activation: a key of :data:`~dm1.nn.mlp.ACTIVATIONS`. Defaults to ``"mish"`` (DM1's).

    Attributes:
        in_keys: the keys :class:`~dm1.nn.FlowVelocityNet` passes to :meth:`forward`, in order.
        out_dim: size of the condition vector.
    """

    def __init__(
        self,
        obs_dim: int,
        obs_horizon: int = 1,
        hidden: int = 128,
        out_dim: int = 64,
        key: NestedKey = "observation",
        activation: str = "mish",
    ) -> None:
        super().__init__()
        self.in_keys = [key]
        self.obs_shape = (obs_horizon, obs_dim)
        self.out_dim = out_dim
        self.mlp = nn.Sequential(
            nn.Linear(obs_horizon * obs_dim, hidden), make_activation(activation), nn.Linear(hidden, out_dim)
        )

    def forward(self, observation: Tensor) -> Tensor:
        _check_shape(self.in_keys[0], observation, self.obs_shape)
        return self.mlp(observation.flatten(-2))
