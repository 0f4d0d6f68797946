"""Training-step cost: MeanFlow vs ReFlow on the same net and batch, and the dispersion overhead.

``test_step_cost_ratios``: the low-dim policy network (residual MLP width 512, depth 3; horizon 4,
action dim 7, obs dim 19, batch 256), issue 2's targets (MeanFlow step <= 1.5x ReFlow step; dispersion
<= 5% of a MeanFlow step); MeanFlow's default (split, hand-written JVP) beside the same split step with
``torch.func.jvp`` and the fused mode.

``test_recipe_step_cost``: the recipes' own network (``PolicySpec`` defaults: width 256, depth 3,
time MLPs 128, condition MLP 128 -> 64) and objectives (the ``rf``, ``mf`` and ``mf_disp`` presets:
MeanFlow with half the rows at ``r = t``, InfoNCE-L2 on three layers at alpha 0.02), batch 256;
reported against issue 11's targets (MeanFlow/ReFlow <= 1.10, dispersion <= 3%), with the
arithmetic floor of each ratio (``docs/results.md``, "Training step").

Command: ``make bench`` or ``.venv/bin/python -m pytest benchmarks/test_step_cost.py -k ratios -s``
(``-k recipe`` for the second); one torch thread.
"""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from dm1.losses import Dispersion, InfoNCEL2, MeanFlowLoss, ReFlowLoss
from dm1.nn import FlowVelocityNet, MLPObsEncoder, PolicySpec, build_velocity_net
from dm1.train import total_loss
from timing import interleaved_medians, write_result

LAYERS = ["time_embed", "interval_embed", "cond_embed"]


class AutodiffJVPNet(FlowVelocityNet):
    """The same network without its hand-written JVP: MeanFlow's split mode falls back to torch.func.jvp."""

    has_time_derivative = False


def make_net(cls=FlowVelocityNet):
    torch.manual_seed(0)
    return cls((4, 7), MLPObsEncoder(19), width=512, depth=3)


def make_batch(b=256):
    return TensorDict({"observation": torch.randn(b, 1, 19), "action": torch.rand(b, 4, 7) * 2 - 1}, [b])


def step_fn(objective, td):
    params = list(objective.parameters())

    def step():
        for p in params:
            p.grad = None
        total_loss(objective(td)).backward()

    return step


def objectives():
    net = make_net()
    return {
        "reflow": ReFlowLoss(net),
        "meanflow": MeanFlowLoss(net),
        "meanflow_fused": MeanFlowLoss(net, jvp="fused"),
        "meanflow_disp": MeanFlowLoss(net, dispersion=Dispersion(make_net(), LAYERS, InfoNCEL2(0.5), 0.5)),
    }


@pytest.mark.parametrize("name", ["reflow", "meanflow", "meanflow_fused", "meanflow_disp"])
def test_step(benchmark, name):
    if name == "meanflow_disp":
        net = make_net()
        objective = MeanFlowLoss(net, dispersion=Dispersion(net, LAYERS, InfoNCEL2(0.5), 0.5))
    else:
        objective = objectives()[name]
    benchmark(step_fn(objective, make_batch()))


def _write(name: str, net: str, threads: int, med: dict, ratios: dict) -> None:
    payload = {
        "threads": threads,
        "batch": 256,
        "net": net,
        "median_ms": {k: v * 1e3 for k, v in med.items()},
    }
    write_result(name, payload | ratios)


def test_step_cost_ratios(threads):
    td = make_batch()
    net = make_net()
    disp_net = make_net()
    fns = {
        "reflow": step_fn(ReFlowLoss(net), td),
        "meanflow": step_fn(MeanFlowLoss(net), td),
        "meanflow_torch_func_jvp": step_fn(MeanFlowLoss(make_net(AutodiffJVPNet)), td),
        "meanflow_fused": step_fn(MeanFlowLoss(net, jvp="fused"), td),
        "meanflow_disp": step_fn(
            MeanFlowLoss(disp_net, dispersion=Dispersion(disp_net, LAYERS, InfoNCEL2(0.5), 0.5)), td
        ),
    }
    med = interleaved_medians(fns, rounds=40)
    ratios = {
        "meanflow_over_reflow": med["meanflow"] / med["reflow"],
        "meanflow_torch_func_jvp_over_reflow": med["meanflow_torch_func_jvp"] / med["reflow"],
        "meanflow_fused_over_reflow": med["meanflow_fused"] / med["reflow"],
        "dispersion_overhead": med["meanflow_disp"] / med["meanflow"] - 1,
    }
    _write("step_cost", "FlowVelocityNet width 512 depth 3", threads, med, ratios)
    assert ratios["meanflow_over_reflow"] <= 1.5
    assert ratios["dispersion_overhead"] <= 0.05


def test_recipe_step_cost(threads):
    from dm1.recipe.presets import preset
    from dm1.recipe.runner import objective

    td = make_batch()
    spec = PolicySpec(chunk_len=4, action_dim=7, obs_dim=19)

    def recipe_objective(name):
        torch.manual_seed(0)
        return objective(preset(name, "can"), build_velocity_net(spec))

    fns = {name: step_fn(recipe_objective(name), td) for name in ("rf", "mf", "mf_disp")}
    med = interleaved_medians(fns, rounds=40)
    ratios = {
        "meanflow_over_reflow": med["mf"] / med["rf"],
        "dispersion_overhead": med["mf_disp"] / med["mf"] - 1,
    }
    _write("step_cost_recipe", "PolicySpec defaults (width 256, depth 3)", threads, med, ratios)
    assert ratios["meanflow_over_reflow"] <= 1.10
    assert ratios["dispersion_overhead"] <= 0.03
