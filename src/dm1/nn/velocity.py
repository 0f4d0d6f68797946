"""``FlowVelocityNet``: the (average-)velocity network ``u(x_t, r, t, obs)`` shared by all objectives."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import nn

from dm1.nn.conditioned import INTERVALS, ConditionedNet
from dm1.nn.embeddings import TimeEmbedding
from dm1.nn.jvp import PrimalInputs, nonlinear_layers, record_primal, tangent, tangent_gaps
from dm1.nn.mlp import ResidualMLP

__all__ = ["EMBEDDING_LAYERS", "INTERVALS", "FlowVelocityNet"]

#: the embedding layers of :class:`FlowVelocityNet` DM1 hooks its dispersion on (``Dispersion(net, list(...))``)
EMBEDDING_LAYERS = ("time_embed", "interval_embed", "cond_embed")


class FlowVelocityNet(ConditionedNet):
    """Velocity network over action chunks; TensorDict in, TensorDict out.

    ``velocity = trunk([x_t.flatten(), time_embed(t), interval_embed(s), cond_embed(obs)])`` reshaped to
    the chunk shape, where ``s = t - r`` (``interval="length"``, MeanFlow's ``(t, t - r)`` conditioning)
    or ``s = r`` (``interval="start"``, DM1's ``(t, r)``). Every embedding is a named submodule
    (``time_embed``, ``interval_embed``, ``cond_embed``, ``trunk``), so :class:`~dm1.losses.Dispersion`
    can hook any of them.

    Args:
        action_shape: ``(horizon, action_dim)``.
        cond_encoder: module mapping its ``in_keys`` tensors to ``[B, cond_encoder.out_dim]``
            (:class:`~dm1.nn.MLPObsEncoder`, :class:`~dm1.nn.ImageObsEncoder` or your own); it becomes
            ``cond_embed``.

    Keyword Args:
        interval: ``"length"`` (embed ``t - r``) or ``"start"`` (embed ``r``). Defaults to ``"length"``.
        time_dim: size of each time embedding. Defaults to ``64``.
        time_hidden: hidden width of an MLP after each sinusoidal time embedding, or ``None`` for none
            (:class:`~dm1.nn.TimeEmbedding`). Defaults to ``128``.
        time_activation: that MLP's activation. Defaults to ``"mish"``.
        time_scale: factor on ``t`` (and on the interval input) before the sinusoidal features
            (:class:`~dm1.nn.SinusoidalEmbedding`). Defaults to ``1.0``.
        width, depth, activation, layer_norm: the trunk (:class:`~dm1.nn.ResidualMLP`). Defaults to
            ``256``, ``3``, ``"silu"``, ``True``.
        keys: ``noisy_action_key``, ``interval_start_key``, ``time_key``, ``velocity_key``,
            ``condition_key`` (:class:`~dm1.nn.ConditionedNet`; defaults ``"x_t"``, ``"r"``, ``"t"``,
            ``"velocity"``, ``"condition"``).

    Keys read: ``x_t`` ``[B, H, A]``, ``r`` and ``t`` ``[B]`` (flow times in ``[0, 1]``), and the
    encoder's keys; written: ``velocity`` ``[B, H, A]``.

    :meth:`encode` writes ``cond_embed``'s output under ``condition_key`` (default ``"condition"``); a
    forward pass that finds that key uses it instead of running the encoder again. Samplers use this to
    encode the observation once per action chunk rather than once per network evaluation (training
    passes never carry the key, so dispersion hooks on ``cond_embed`` see every training pass).
    """

    def __init__(
        self,
        action_shape: Sequence[int],
        cond_encoder: nn.Module,
        *,
        interval: str = "length",
        time_dim: int = 64,
        time_hidden: int | None = 128,
        time_activation: str = "mish",
        time_scale: float = 1.0,
        width: int = 256,
        depth: int = 3,
        activation: str = "silu",
        layer_norm: bool = True,
        **keys: NestedKey,
    ) -> None:
        super().__init__(action_shape, cond_encoder, interval=interval, **keys)
        self.time_embed = TimeEmbedding(time_dim, time_hidden, time_activation, time_scale)
        self.interval_embed = TimeEmbedding(time_dim, time_hidden, time_activation, time_scale)
        chunk = self.action_shape[0] * self.action_shape[1]
        self.trunk = ResidualMLP(
            chunk + 2 * time_dim + cond_encoder.out_dim, chunk, width, depth, activation, layer_norm
        )

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        x_t = self._noisy_action(tensordict)
        t, r = tensordict.get(self.time_key), tensordict.get(self.interval_start_key)
        time_parts = (self.time_embed(t), self.interval_embed(self._interval(r, t)))
        velocity = self._trunk(x_t, time_parts, self._condition(tensordict))
        tensordict.set(self.out_keys[0], velocity)
        return tensordict

    # Tensor-level pieces of :meth:`forward`, for samplers that reuse what does not change between calls
    # (:meth:`~dm1.nn.FlowPolicy.sample`): the condition of an observation, the time features of a step.

    @property
    def has_feature_path(self) -> bool:
        """Whether :meth:`time_features` and :meth:`velocity_from_features` reproduce :meth:`forward` (it
        and the condition are this class's own, not a subclass's)."""
        return (
            type(self).forward is FlowVelocityNet.forward
            and type(self)._condition is FlowVelocityNet._condition
        )

    def time_features(self, r: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """``[B, 2 * time_dim]``: ``time_embed(t)`` and ``interval_embed(t - r or r)`` side by side."""
        return torch.cat([self.time_embed(t), self.interval_embed(self._interval(r, t))], dim=-1)

    def velocity_from_features(
        self, x_t: torch.Tensor, time_features: torch.Tensor, condition: torch.Tensor
    ) -> torch.Tensor:
        """``[B, H, A]`` velocity from ``x_t`` ``[B, H, A]``, :meth:`time_features` and the condition
        ``[B, cond_dim]`` (``cond_embed``'s output): equal to :meth:`forward`'s."""
        return self._trunk(x_t, (time_features,), condition)

    def _trunk(
        self, x_t: torch.Tensor, time_parts: Sequence[torch.Tensor], condition: torch.Tensor
    ) -> torch.Tensor:
        features = torch.cat([x_t.flatten(1), *time_parts, condition], dim=-1)
        return self.trunk(features).view_as(x_t)

    def _moving_parts(self) -> tuple[nn.Module, ...]:
        """The parts whose input moves along the tangent ``(dx_t, 0, 1)``: ``t`` (``time_embed``), ``t - r``
        (``interval_embed`` with ``interval="length"``) and everything (``trunk``)."""
        if self.interval == "length":
            return self.time_embed, self.interval_embed, self.trunk
        return self.time_embed, self.trunk

    @property
    def time_derivative_gaps(self) -> list[str]:
        """Why :meth:`time_derivative` would not be exact for this network, one entry each (empty: it is).
        It needs hand-written JVP rules (:mod:`dm1.nn.jvp`) for every layer of the time embeddings and
        the trunk (a layer without one is named by its path, e.g. ``"trunk.output.0 (ReLU)"``), a
        condition (and ``r`` with ``interval="start"``) with zero tangent, no nonlinear layer shared
        between the parts, and this class's own :meth:`forward`."""
        gaps = []
        if not self.has_feature_path:  # the JVP rules assume this class's forward and condition
            gaps.append(f"{type(self).__name__} overrides forward or _condition")
        reads = {self.noisy_action_key, self.interval_start_key, self.time_key} & set(self.obs_keys)
        if reads:  # the condition must not depend on x_t, r or t (zero tangent)
            gaps.append(f"the condition reads the flow inputs {sorted(map(str, reads))}")
        names = {"time_embed": self.time_embed, "interval_embed": self.interval_embed, "trunk": self.trunk}
        moving = {name: part for name, part in names.items() if part in self._moving_parts()}
        for name, part in moving.items():
            gaps += tangent_gaps(part, name)
        layers = nonlinear_layers(*moving.values())
        if len(layers) != len(set(layers)):
            gaps.append("a nonlinear layer shared between time_embed, interval_embed and trunk")
        still = [self.cond_embed] + ([self.interval_embed] if self.interval == "start" else [])
        if set(layers) & set(nonlinear_layers(*still)):
            gaps.append(
                "a nonlinear layer shared with the condition (or interval) embedding, whose tangent is 0"
            )
        return gaps

    @property
    def has_time_derivative(self) -> bool:
        """Whether :meth:`time_derivative` is exact for this network (no :attr:`time_derivative_gaps`)."""
        return not self.time_derivative_gaps

    @contextmanager
    def record_primal(self) -> Iterator[PrimalInputs]:
        """Record what :meth:`time_derivative` needs from the forward passes run inside the block."""
        with record_primal(*self._moving_parts()) as inputs:
            yield inputs

    def time_derivative(
        self, inputs: PrimalInputs, dx_t: torch.Tensor, rows: torch.Tensor | slice | None = None
    ) -> torch.Tensor:
        """``du/dt = dx_t . grad_x u + d_t u``, the JVP with tangent ``(dx_t, 0, 1)`` on ``(x_t, r, t)``
        that MeanFlow's target needs, for ``rows`` of a forward pass recorded by :meth:`record_primal`.

        Args:
            inputs: the recording.
            dx_t: tangent of ``x_t`` for the chosen rows, ``[R, H, A]``.
            rows: their indices ``[R]`` in the recorded batch, or a ``slice`` (``None``: all rows).

        Returns ``[R, H, A]``; equal to ``torch.func.jvp`` of :meth:`forward` to float rounding, for about
        the cost of one forward pass's matrix products over ``R`` rows (no second primal pass).
        """
        ones = dx_t.new_ones(dx_t.shape[0])
        dtime = tangent(self.time_embed, ones, inputs, rows)
        if self.interval == "length":  # d(t - r)/dt = 1
            dinterval = tangent(self.interval_embed, ones, inputs, rows)
        else:
            dinterval = dx_t.new_zeros(dx_t.shape[0], self.interval_embed.dim)
        dcond = dx_t.new_zeros(dx_t.shape[0], self.cond_embed.out_dim)
        du = tangent(self.trunk, torch.cat([dx_t.flatten(1), dtime, dinterval, dcond], dim=-1), inputs, rows)
        return du.view_as(dx_t)
