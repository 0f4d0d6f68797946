"""MeanFlow objective with a JVP target (Geng et al. 2025; DM1, Zou et al. 2026)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from contextlib import contextmanager, nullcontext

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor
from torch.func import jvp
from torch.nn.attention import SDPBackend, sdpa_kernel

from dm1.losses.dispersion_hooks import Dispersion, FeatureStore
from dm1.losses.flow_base import FlowLoss
from dm1.losses.time_sampling import LogitNormal, TimeSampler, as_time_sampler, sample_interval
from dm1.paths import conditional_velocity, interpolate
from dm1.utils.checks import check_range, check_real

__all__ = ["MeanFlowLoss", "meanflow_target"]

_JVP_MODES = ("split", "autograd", "fused")


@contextmanager
def forward_ad_safe_attention():
    """Attention kernels usable under forward-mode AD: flash / memory-efficient SDPA have no JVP rule."""
    with sdpa_kernel(SDPBackend.MATH):
        yield


def meanflow_target(
    velocity: Callable, x_t: Tensor, r: Tensor, t: Tensor, v: Tensor, *, has_aux: bool = False
) -> tuple:
    r"""``(u, u_tgt)`` for the MeanFlow identity ``u = v - (t - r) du/dt`` (``(u, u_tgt, aux)`` with aux).

    ``du/dt = v . grad_x u + d_t u`` is one Jacobian-vector product of ``velocity(x, r, t)`` with tangent
    ``(v, 0, 1)`` for ``(x, r, t)`` (``r`` is held fixed along the trajectory). ``x_t``, ``v``: ``[B, ...]``;
    ``r``, ``t``: ``[B]``. ``u_tgt`` is detached (stop-gradient); ``u`` keeps its graph. With
    ``has_aux=True`` the function returns ``(u, aux)`` and ``aux`` is passed through (tensors captured
    inside the JVP carry gradient only when they leave it this way).
    """
    tangents = (v, torch.zeros_like(r), torch.ones_like(t))
    with forward_ad_safe_attention():
        u, dudt, *aux = jvp(velocity, (x_t, r, t), tangents, has_aux=has_aux)
    return (u, target_from_derivative(v, r, t, dudt), *aux)


def target_from_derivative(v: Tensor, r: Tensor, t: Tensor, dudt: Tensor) -> Tensor:
    """``sg(v - (t - r) du/dt)``; ``v``, ``dudt``: ``[B, ...]``, ``r``, ``t``: ``[B]``."""
    gap = (t - r).reshape(-1, *([1] * (v.ndim - 1)))
    return (v - gap * dudt).detach()


def _rows_below(r: Tensor, t: Tensor) -> Tensor | slice:
    """The rows with ``r < t`` (those whose target needs ``du/dt``): a ``slice`` when they form one
    contiguous block (:func:`sample_interval` puts them last), else their indices ``[R]`` (empty: none)."""
    idx = (r < t).nonzero().squeeze(-1)
    if idx.numel() and int(idx[-1]) - int(idx[0]) + 1 == idx.numel():
        return slice(int(idx[0]), int(idx[-1]) + 1)
    return idx


class MeanFlowLoss(FlowLoss):
    r"""MeanFlow: regress the average velocity on a stop-gradient target from the MeanFlow identity.

    .. math:: \mathcal{L} = \mathbb{E}\, w \,\| u_\theta(x_t, r, t, o) - \mathrm{sg}(u_{tgt}) \|^2,
              \qquad u_{tgt} = v - (t - r)\,(v \cdot \nabla_x u_\theta + \partial_t u_\theta),
              \qquad v = \epsilon - a

    with ``x_t = (1 - t) a + t eps`` (noise at ``t = 1``), ``(r, t)`` from :func:`sample_interval` (two
    draws of ``time_sampler``, ``t`` the larger, a fraction ``flow_ratio`` with ``r = t``), and the
    adaptive weight ``w = sg(1 / (||delta||^2 + c)^p)`` (``p = adaptive_p``, off by default). One-step
    sampling: ``a = eps - u(eps, 0, 1)`` (:class:`~dm1.samplers.MeanFlowSampler`).

    Two ways to get ``du/dt`` (same values and gradients; tested):

    - ``jvp="split"`` (default): ``u`` from an ordinary forward pass over the batch (it carries the
      gradient and the dispersion features) and ``du/dt``, without gradient, for only the samples with
      ``r < t`` (``r = t`` multiplies ``du/dt`` by zero). Cheapest. A network that offers hand-written
      JVPs (``time_derivative_gaps``, ``record_primal``, ``time_derivative``, as
      :class:`~dm1.nn.FlowVelocityNet` does) gets ``du/dt`` from the activations of that same forward
      pass, with no second pass, so augmentation or dropout outside its trunk is fine; if one of its
      layers has no rule (a GELU in the trunk, say), construction raises ``ValueError`` naming it rather
      than silently taking the slower path. A network without that interface (your own module) gets
      the ``"autograd"`` path.
    - ``jvp="autograd"``: as ``"split"``, but ``du/dt`` from a second, ``torch.func.jvp`` pass over the
      ``r < t`` rows, whose primal output is compared with ``u``: if the network is not deterministic in
      training mode, that raises an error asking for ``jvp="fused"``. Any network; about one more
      forward pass (with forward-mode AD) over those rows.
    - ``jvp="fused"``: one JVP over the whole batch with gradient enabled; ``u`` is its primal output and
      the dispersion features leave the JVP as auxiliary outputs. For stochastic networks without
      hand-written JVPs.

    Args:
        mean_velocity_net: see :class:`~dm1.losses.flow_base.FlowLoss`.

    Keyword Args:
        flow_ratio: fraction of the batch with ``r = t``. Defaults to ``0.5`` (DM1).
        time_sampler: distribution of the two time draws. A string names one as recipes store it
            (:func:`~dm1.losses.time_sampling.as_time_sampler`). Defaults to ``LogitNormal(-0.4, 1.0)``.
        adaptive_p: power of the adaptive weight; 0 disables it. Defaults to ``0.0``.
        adaptive_c: its offset ``c``. Defaults to ``1e-3``.
        jvp: ``"split"``, ``"autograd"`` or ``"fused"``. Defaults to ``"split"``.
        dispersion, action_bounds, reduction, observation_draws: see :class:`~dm1.losses.flow_base.FlowLoss`.

    Output keys: ``loss_meanflow``, optional dispersion terms, ``mse`` (unweighted), ``frac_r_eq_t``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from dm1.losses import Dispersion, InfoNCEL2
        >>> from dm1.nn import FlowVelocityNet, MLPObsEncoder
        >>> net = FlowVelocityNet((4, 2), MLPObsEncoder(obs_dim=3), width=32, depth=1)
        >>> disp = Dispersion(net, ["time_embed", "interval_embed", "cond_embed"], InfoNCEL2(0.5), weight=0.5)
        >>> loss = MeanFlowLoss(net, dispersion=disp)
        >>> td = TensorDict({"observation": torch.randn(8, 1, 3), "action": torch.rand(8, 4, 2)}, [8])
        >>> out = loss(td)
        >>> (out["loss_meanflow"] + out["loss_dispersive"]).backward()
    """

    loss_name = "meanflow"
    default_sampler = "meanflow"

    def __init__(
        self,
        mean_velocity_net: TensorDictModuleBase,
        *,
        flow_ratio: float = 0.5,
        time_sampler: TimeSampler | str | None = None,
        adaptive_p: float = 0.0,
        adaptive_c: float = 1e-3,
        jvp: str = "split",
        dispersion: Dispersion | Sequence[Dispersion] | None = None,
        action_bounds: tuple[float, float] | None = (-1.0, 1.0),
        reduction: str = "mean",
        observation_draws: int = 1,
    ) -> None:
        super().__init__(
            mean_velocity_net,
            dispersion=dispersion,
            action_bounds=action_bounds,
            reduction=reduction,
            observation_draws=observation_draws,
        )
        check_range("flow_ratio", flow_ratio, low=0, high=1)
        if jvp not in _JVP_MODES:
            raise ValueError(f"jvp must be one of {_JVP_MODES}, got {jvp!r}")
        self.flow_ratio = flow_ratio
        self.time_sampler = as_time_sampler(time_sampler, LogitNormal(-0.4, 1.0))
        self.adaptive_p = check_real("adaptive_p", adaptive_p)
        self.adaptive_c = check_real("adaptive_c", adaptive_c, positive=True)
        gaps = getattr(mean_velocity_net, "time_derivative_gaps", ())
        if jvp == "split" and gaps:
            raise ValueError(
                f"MeanFlowLoss(jvp='split'): {type(mean_velocity_net).__name__} has no hand-written JVP for "
                f"{'; '.join(gaps)}. jvp='autograd' takes a torch.func.jvp pass for it (slower), "
                "jvp='fused' one JVP pass over the batch"
            )
        self.jvp = jvp

    def _split_target(
        self, td: TensorDictBase, x_t: Tensor, r: Tensor, t: Tensor, v: Tensor, idx: Tensor | slice
    ) -> tuple[Tensor, Tensor, list[FeatureStore] | None]:
        """``idx``: the rows with ``r < t`` (a slice, or indices)."""
        net = self.velocity_net
        hand_written = self.jvp == "split" and getattr(net, "has_time_derivative", False)
        with self._capture() as features, net.record_primal() if hand_written else nullcontext() as primal:
            if not hand_written and hasattr(net, "encode") and hasattr(net, "condition_key"):
                # the second pass reuses this condition: a random shift in the encoder is drawn once
                td = td.copy().set(net.condition_key, net.encode(td.copy()).get(net.condition_key))
            u = self._velocity(td, x_t, r, t)
        target = v.clone()
        if not (idx.stop > idx.start if isinstance(idx, slice) else idx.numel()):
            return u, target, features
        with torch.no_grad():
            if hand_written:
                dudt = net.time_derivative(primal, v[idx], idx)
                target[idx] = target_from_derivative(v[idx], r[idx], t[idx], dudt)
                return u, target, features
            sub = self._observations(td, idx)
            u_sub, target[idx] = meanflow_target(
                lambda x, r_, t_: self._velocity(sub, x, r_, t_), x_t[idx], r[idx], t[idx], v[idx]
            )
        if not torch.allclose(u_sub, u[idx].detach(), rtol=1e-4, atol=1e-5):
            raise RuntimeError(
                "MeanFlowLoss(jvp='split'): the network gave different outputs for the same inputs "
                "(dropout or augmentation inside it?); use jvp='fused', which runs a single pass"
            )
        return u, target, features

    def _fused_target(
        self, td: TensorDictBase, x_t: Tensor, r: Tensor, t: Tensor, v: Tensor, idx: Tensor | slice
    ) -> tuple[Tensor, Tensor, list[FeatureStore] | None]:
        def velocity_and_features(x, r_, t_):
            with self._capture() as features:
                u_ = self._velocity(td, x, r_, t_)
            return u_, features if features is not None else []

        u, target, features = meanflow_target(velocity_and_features, x_t, r, t, v, has_aux=True)
        return u, target, features if self.dispersions else None

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        action, mask = self._read_batch(tensordict)
        noise = self._given(tensordict, "given_noise", lambda: torch.randn_like(action))
        t = tensordict.get(self.tensor_keys.given_time, None)
        batch = action.shape[0]
        if t is None:  # the r < t rows come last (sample_interval), known without reading r, t back
            r, t = sample_interval(self.time_sampler, batch, self.flow_ratio, device=action.device)
            rows = slice(round(self.flow_ratio * batch), batch)
        else:  # a given t without a given r means r = t
            r = self._given(tensordict, "given_interval_start", lambda: t)
            rows = _rows_below(r, t)
        x_t = interpolate(action, noise, t)
        v = conditional_velocity(action, noise)
        compute = self._fused_target if self.jvp == "fused" else self._split_target
        u, target, features = compute(tensordict, x_t, r, t, v, rows)
        sq_error = self._per_sample_sq_error(u, target, mask)
        if self.adaptive_p > 0:
            weight = (sq_error.detach() + self.adaptive_c).pow(-self.adaptive_p)
            per_sample = weight * sq_error
        else:
            per_sample = sq_error
        return self._output(per_sample, features, mse=sq_error.mean(), frac_r_eq_t=(r == t).float().mean())
