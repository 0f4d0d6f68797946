"""Shared machinery of the flow objectives (ReFlow, ShortCut, MeanFlow).

Time convention (``docs/conventions.md``, the path in :mod:`dm1.paths.linear`): data at ``t = 0``,
noise at ``t = 1``,

    x_t = (1 - t) a + t eps,        v = dx_t/dt = eps - a,

and a velocity network ``u(x_t, r, t, obs)`` returns the *average* velocity over ``[r, t]`` (``r <= t``),
so that ``x_r = x_t - (t - r) u``. ``r = t`` gives the instantaneous velocity (ReFlow always uses it).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import Tensor, nn
from torchrl.objectives import LossModule

from dm1.losses.dispersion_hooks import Dispersion, FeatureStore
from dm1.utils.checks import check_range

__all__ = ["FlowLoss"]

_REDUCTIONS = ("mean", "sum", "none")


class FlowLoss(LossModule):
    """Base class of dm1's flow objectives (not used directly).

    Subclasses implement :meth:`forward` with :meth:`_read_batch`, :meth:`_velocity`, :meth:`_capture`
    and :meth:`_output`.

    Args:
        velocity_net: a ``TensorDictModuleBase`` reading ``noisy_action``, ``interval_start``, ``time`` and
            its observation keys, writing ``velocity`` of the action's shape ``[B, horizon, action_dim]``.

    Keyword Args:
        dispersion: optional :class:`~dm1.losses.Dispersion` hooked on layers of ``velocity_net``, or a
            sequence of them (e.g. InfoNCE-L2 on ``cond_embed`` and covariance on ``time_embed``) on
            disjoint layers; adds ``loss_dispersive`` (their sum) and per-layer ``dispersive_<layer>``
            to the output. They are kept in ``self.dispersions``. Defaults to ``None``.
        action_bounds: data actions are clamped to ``[low, high]`` before the loss (normalised actions
            live in ``[-1, 1]``); ``None`` disables it. Defaults to ``(-1.0, 1.0)``.
        reduction: ``"mean"``, ``"sum"`` or ``"none"`` (per-sample losses ``[B * observation_draws]``)
            over the batch. Defaults to ``"mean"``.
        observation_draws: ``K``, the (noise, time) draws per observation. With ``K > 1`` each of the
            batch's ``B`` observations is encoded once (``velocity_net.encode``: a network with
            ``encode`` and ``condition_key``, as :class:`~dm1.nn.FlowVelocityNet`), its condition
            repeated for ``K`` flow rows (observation ``i`` serves rows ``i K ... i K + K - 1``), so a
            step of ``B K`` flow rows pays the encoder for ``B`` observations: what an image encoder
            costs, halved at ``K = 2`` for the same flow rows. Dispersion hooks on ``cond_embed`` and
            inside it see the ``B`` observations once each; the time embeddings see all ``B K`` rows.
            Given draws (``given_noise``...) need ``K = 1``. Defaults to ``1``.
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys.

        Attributes:
            action: clean action chunk, ``[B, horizon, action_dim]``. Defaults to ``"action"``.
            action_mask: optional bool ``[B, horizon]``; False marks padded steps past an episode's end,
                which are excluded from the loss. Defaults to ``"action_mask"``.
            noisy_action: where the loss writes ``x_t`` for the network. Defaults to ``"x_t"``.
            time: where the loss writes ``t`` ``[B]``. Defaults to ``"t"``.
            interval_start: where the loss writes ``r`` ``[B]``. Defaults to ``"r"``.
            velocity: the network's output. Defaults to ``"velocity"``.
            given_noise, given_time, given_interval_start: optional inputs, the random draws to use
                instead of drawing them (``eps`` ``[B, H, A]``, ``t`` and ``r`` ``[B]``): a run whose draws
                are fixed, e.g. to compare sharded and single-process training. Defaults to
                ``"given_noise"``, ``"given_t"``, ``"given_r"``.
        """

        action: NestedKey = "action"
        action_mask: NestedKey = "action_mask"
        noisy_action: NestedKey = "x_t"
        time: NestedKey = "t"
        interval_start: NestedKey = "r"
        velocity: NestedKey = "velocity"
        given_noise: NestedKey = "given_noise"
        given_time: NestedKey = "given_t"
        given_interval_start: NestedKey = "given_r"

    default_keys = _AcceptedKeys
    #: suffix of the main loss key, ``loss_<loss_name>``
    loss_name: str = "flow"
    #: the sampler (key of :data:`dm1.samplers.SAMPLERS`) that integrates what this objective trains
    default_sampler: str

    @classmethod
    def sampler_options(cls, options: Mapping[str, object]) -> dict[str, object]:
        """The keyword arguments a sampler of this objective's network needs from the objective's
        ``options`` (e.g. a diffusion schedule; stored in :class:`~dm1.nn.PolicySpec`); none for a flow."""
        return {}

    def __init__(
        self,
        velocity_net: TensorDictModuleBase,
        *,
        dispersion: Dispersion | Sequence[Dispersion] | None = None,
        action_bounds: tuple[float, float] | None = (-1.0, 1.0),
        reduction: str = "mean",
        observation_draws: int = 1,
    ) -> None:
        super().__init__()
        check_range("observation_draws", observation_draws, low=1, integer=True)
        if observation_draws > 1 and not (
            hasattr(velocity_net, "encode") and hasattr(velocity_net, "condition_key")
        ):
            raise ValueError(
                f"observation_draws={observation_draws} needs a velocity_net with encode() and condition_key "
                f"(as dm1.nn.FlowVelocityNet) to encode each observation once; {type(velocity_net).__name__} has not"
            )
        if reduction not in _REDUCTIONS:
            raise ValueError(f"reduction must be one of {_REDUCTIONS}, got {reduction!r}")
        if action_bounds is not None and not action_bounds[0] < action_bounds[1]:
            raise ValueError(f"action_bounds must be (low, high) with low < high, got {action_bounds}")
        self.velocity_net = velocity_net
        self.dispersions = nn.ModuleList(_dispersion_list(dispersion))
        self.action_bounds = action_bounds
        self.reduction = reduction
        self.observation_draws = observation_draws
        self._check_net_keys()

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        """No value estimator; only re-checks that the network reads the configured keys."""
        self._check_net_keys()

    def _check_net_keys(self) -> None:
        in_keys = getattr(self.velocity_net, "in_keys", None)
        if in_keys is None:
            return
        keys = self.tensor_keys
        missing = [k for k in (keys.noisy_action, keys.interval_start, keys.time) if k not in in_keys]
        if missing:
            raise KeyError(
                f"velocity_net does not read {missing} (its in_keys are {list(in_keys)}); "
                "rename the network's inputs or call set_keys(noisy_action=..., time=..., interval_start=...)"
            )

    @property
    def in_keys(self) -> list[NestedKey]:
        keys = self.tensor_keys
        net_keys = [k for k in getattr(self.velocity_net, "in_keys", []) if k not in self._written_keys()]
        return [keys.action, keys.action_mask, *net_keys]

    @property
    def out_keys(self) -> list[str]:
        out = [f"loss_{self.loss_name}"]
        if self.dispersions:
            out.append("loss_dispersive")
        return out

    def _written_keys(self) -> tuple[NestedKey, ...]:
        keys = self.tensor_keys
        return (keys.noisy_action, keys.interval_start, keys.time, keys.velocity)

    # -- pieces used by the subclasses -------------------------------------------------------------

    def _read_batch(self, tensordict: TensorDictBase) -> tuple[Tensor, Tensor | None]:
        """The clean action chunk ``[B K, H, A]`` (clamped to ``action_bounds``; each of the ``B`` rows
        repeated ``K = observation_draws`` times) and the mask ``[B K, H]``."""
        keys = self.tensor_keys
        action = tensordict.get(keys.action, None)
        if action is None:
            raise KeyError(f"{type(self).__name__}: input has no action key {keys.action!r}")
        if action.ndim < 2 or action.shape[0] == 0:
            raise ValueError(
                f"{type(self).__name__}: action {keys.action!r} must be [B, horizon, action_dim], "
                f"got shape {tuple(action.shape)}"
            )
        self._check_dtypes(tensordict)
        if self.action_bounds is not None:
            action = action.clamp(*self.action_bounds)
        mask = tensordict.get(keys.action_mask, None)
        if mask is not None and mask.dtype != torch.bool:
            raise TypeError(
                f"{type(self).__name__}: action_mask {keys.action_mask!r} must be bool (True: a real action, "
                f"False: padding), got {mask.dtype}; a 0/1 mask converts with mask.bool()"
            )
        if mask is not None and mask.shape != action.shape[: mask.ndim]:
            raise ValueError(
                f"{type(self).__name__}: action_mask {keys.action_mask!r} of shape {tuple(mask.shape)} "
                f"does not match action {keys.action!r} of shape {tuple(action.shape)}"
            )
        if self.observation_draws > 1:
            given = [
                k
                for k in (keys.given_noise, keys.given_time, keys.given_interval_start)
                if tensordict.get(k, None) is not None
            ]
            if given:
                raise ValueError(
                    f"{type(self).__name__}: given draws {given} need observation_draws=1, got {self.observation_draws}"
                )
            action = action.repeat_interleave(self.observation_draws, 0)
            mask = mask.repeat_interleave(self.observation_draws, 0) if mask is not None else None
        return action, mask

    def _check_dtypes(self, tensordict: TensorDictBase) -> None:
        """Floating inputs (the action and the network's observation keys) share the dtype of the network's
        parameters; no silent cast: a float64 batch into a float32 net is refused, naming the key."""
        dtype = next((p.dtype for p in self.velocity_net.parameters() if p.is_floating_point()), None)
        if dtype is None:
            return
        for key in (self.tensor_keys.action, *self.in_keys):
            value = tensordict.get(key, None)
            if isinstance(value, Tensor) and value.is_floating_point() and value.dtype != dtype:
                raise TypeError(
                    f"{type(self).__name__}: {key!r} is {value.dtype} but velocity_net's parameters are "
                    f"{dtype}; cast the batch (batch.to({dtype})) or the network (net.to({value.dtype}))"
                )

    def _with_inputs(self, tensordict: TensorDictBase, x_t: Tensor, r: Tensor, t: Tensor) -> TensorDictBase:
        """A shallow copy of ``tensordict`` with the network inputs ``x_t``, ``r``, ``t`` set."""
        keys = self.tensor_keys
        td = tensordict.copy()
        td.set(keys.noisy_action, x_t)
        td.set(keys.interval_start, r)
        td.set(keys.time, t)
        return td

    def _given(self, tensordict: TensorDictBase, name: str, draw: Callable[[], Tensor]) -> Tensor:
        """The input under the key ``tensor_keys.<name>`` if present (a given random draw), else ``draw()``."""
        given = tensordict.get(getattr(self.tensor_keys, name), None)
        return draw() if given is None else given

    def _observations(self, tensordict: TensorDictBase, rows: slice | Tensor) -> TensorDictBase:
        """The observations of the flow rows ``rows`` (a slice or indices of the ``B K`` rows), one per row."""
        if self.observation_draws == 1:
            return tensordict[rows]
        flow_rows = torch.arange(tensordict.batch_size[0] * self.observation_draws, device=tensordict.device)
        return tensordict[flow_rows[rows] // self.observation_draws]

    def _velocity(self, tensordict: TensorDictBase, x_t: Tensor, r: Tensor, t: Tensor) -> Tensor:
        """``u(x_t, r, t, obs)`` from the network, on a shallow copy of ``tensordict``; when ``x_t`` has
        ``K`` rows per observation of ``tensordict``, each observation is encoded once (``observation_draws``)."""
        keys = self.tensor_keys
        if self.observation_draws > 1 and x_t.shape[0] != tensordict.batch_size[0]:
            rows, observations = x_t.shape[0], tensordict.batch_size[0]
            if rows != observations * self.observation_draws:
                raise ValueError(
                    f"{type(self).__name__}: {rows} flow rows for {observations} observations "
                    f"(observation_draws={self.observation_draws})"
                )
            key = self.velocity_net.condition_key
            condition = tensordict.get(key, None)  # already encoded (MeanFlow's two-pass target)
            if condition is None:
                condition = self.velocity_net.encode(tensordict.copy()).get(key)
            tensordict = TensorDict({key: condition.repeat_interleave(self.observation_draws, 0)}, [rows])
        u = self.velocity_net(self._with_inputs(tensordict, x_t, r, t)).get(keys.velocity)
        if u.shape != x_t.shape:
            raise ValueError(
                f"velocity_net wrote {keys.velocity!r} of shape {tuple(u.shape)}, expected {tuple(x_t.shape)}"
            )
        return u

    @contextmanager
    def _capture(self) -> Iterator[list[FeatureStore] | None]:
        """Context recording the dispersion features: one store per dispersion (``None`` without any)."""
        if not self.dispersions:
            yield None
            return
        with ExitStack() as stack:
            yield [stack.enter_context(d.capture()) for d in self.dispersions]

    @staticmethod
    def _per_sample_sq_error(pred: Tensor, target: Tensor, mask: Tensor | None) -> Tensor:
        """Mean squared error per sample ``[B]`` over the valid (unmasked) entries, in float32 at least
        (a bfloat16 autocast forward pass gives bfloat16 predictions)."""
        err = (
            (pred.float() - target.float()).pow(2) if pred.dtype == torch.bfloat16 else (pred - target).pow(2)
        )
        if mask is None:
            return err.flatten(1).mean(1)
        weight = mask.to(err.dtype).reshape(*mask.shape, *([1] * (err.ndim - mask.ndim))).expand_as(err)
        return (err * weight).flatten(1).sum(1) / weight.flatten(1).sum(1).clamp_min(1.0)

    def _reduce(self, per_sample: Tensor) -> Tensor:
        if self.reduction == "mean":
            return per_sample.mean()
        if self.reduction == "sum":
            return per_sample.sum()
        return per_sample

    def _output(
        self, per_sample: Tensor, features: list[FeatureStore] | None, **diagnostics: Tensor
    ) -> TensorDict:
        """``loss_<name>``, the dispersion terms (summed over the dispersions), and detached diagnostics."""
        out = TensorDict({f"loss_{self.loss_name}": self._reduce(per_sample)}, batch_size=[])
        if self.dispersions:
            terms = [d(store) for d, store in zip(self.dispersions, features, strict=True)]
            for term in terms:
                out.update(term.exclude("loss_dispersive"))
            out.set("loss_dispersive", torch.stack([term["loss_dispersive"] for term in terms]).sum())
        for name, value in diagnostics.items():
            out.set(name, value.detach())
        return out


def _dispersion_list(dispersion: Dispersion | Sequence[Dispersion] | None) -> list[Dispersion]:
    """``dispersion`` as a list, checked: :class:`Dispersion` objects on disjoint layers."""
    if dispersion is None:
        return []
    items = [dispersion] if isinstance(dispersion, Dispersion) else list(dispersion)
    wrong = [type(d).__name__ for d in items if not isinstance(d, Dispersion)]
    if wrong:
        raise TypeError(f"dispersion must be a Dispersion or a sequence of them, got {wrong}")
    seen: dict[str, int] = {}
    for i, d in enumerate(items):
        for layer in d.layers:
            if layer in seen:
                raise ValueError(
                    f"layer {layer!r} is hooked by dispersion {seen[layer]} and dispersion {i}; give each "
                    "layer one Dispersion (several regularizers on one layer: hook its submodules or add "
                    "their losses in a DispersiveLoss of your own)"
                )
            seen[layer] = i
    return items
