"""The image Square recipe's training step, today's against the former one, side by side (issue 40, item 1).

One step is :meth:`dm1.train.Trainer.train_step`, what the recipe repeats: a batch from the replay buffer (index records
gathered from the frames by :class:`~dm1.data.chunks.GatherChunks`), the ``mf_disp_image`` objective
on Square (two 84x84 cameras with a CNN each, the arm's proprioception, batch 128, InfoNCE-L2 on the
embeddings), backward, AdamW, the schedule and the EMA. The frames are synthetic (40 demonstrations of
250 steps, uint8 noise images of Square's cameras): the step's cost does not depend on what the pixels
show. Variants, each with its own network (same initial weights), timed in turn over rounds:

- ``former``: the step as it was: ``MeanFlowLoss(jvp="fused")`` (one ``torch.func.jvp`` over the whole
  network, the image encoder included), the random shift on float frames by advanced indexing
  (:class:`FormerRandomShift`) and the pixels centred elementwise before the first convolution
  (:class:`FormerFirstConv`), both kept here as the baseline;
- ``split``: today's JVP path instead (``jvp="split"``: one ordinary forward pass; ``du/dt`` from the
  trunk's hand-written JVP rules over the ``r < t`` rows, :meth:`~dm1.nn.FlowVelocityNet.time_derivative`);
- ``split_shift``: and today's :class:`~dm1.nn.RandomShift` (uint8 frames, stacked crops);
- ``split_shift_pixelconv``: and today's :class:`~dm1.nn.PixelConv2d` (the centring folded into the
  first convolution's weights);
- ``today``: and the CNN's convolutions on channels-last frames (:class:`~dm1.nn.ConvEncoder`): the
  recipe's step;
- ``today_draws2``: and half the observations per batch, each with 2 (noise, time) draws
  (``observation_draws=2``): the same 128 flow rows for half the encoder's work.

The first five changes keep the function: the same losses and gradients to float rounding
(``tests/test_nn.py``), so success per step is the former one's and the step rate is the whole
difference. The last one changes what a step learns from; its success per step is measured by training
(``docs/results.md``, "A faster image step").

Reported: median seconds per step of each, steps/s, and each variant's speed-up over ``former``.
Command (nothing else running)::

    .venv/bin/python -m pytest benchmarks/test_image_step.py --benchmark-enable -s

``DM1_BENCH_IMAGE_THREADS`` (default 2, the recipe's), ``DM1_BENCH_IMAGE_ROUNDS`` (default 20) and
``DM1_BENCH_IMAGE_BATCH`` (default: the recipe's) set the run; the result goes to
``benchmarks/out/image_step.json``.
"""

from __future__ import annotations

import copy
import os
import platform

import torch
from tensordict import TensorDict
from torch import Tensor, nn
from torch.nn import functional as F
from torchrl.data import RandomSampler, TensorDictReplayBuffer, TensorStorage

from dm1.cli.types import torch_threads
from dm1.data.chunks import GatherChunks, chunk_indices
from dm1.nn import build_velocity_net
from dm1.recipe.presets import preset
from dm1.recipe.runner import objective, policy_spec
from dm1.tasks import get_task
from dm1.train import LogConfig, Trainer

DEMOS, DEMO_STEPS = 40, 250


class FormerRandomShift(nn.Module):
    """The random shift as dm1 had it before issue 40: frames converted to float in ``[0, 1]`` first,
    then one advanced-indexing gather over a channels-last view. Same offsets and same pixels as
    :class:`~dm1.nn.RandomShift` of the uint8 frames (``tests/test_nn.py``)."""

    def __init__(self, pad: int) -> None:
        super().__init__()
        self.pad = pad

    def forward(self, images: Tensor) -> Tensor:
        images = images.float() / 255.0 if images.dtype == torch.uint8 else images
        n, _, h, w = images.shape
        padded = F.pad(images, (self.pad,) * 4, mode="replicate")
        offsets = torch.randint(0, 2 * self.pad + 1, (n, 2))
        rows = (torch.arange(h) + offsets[:, :1])[:, :, None]
        cols = (torch.arange(w) + offsets[:, 1:])[:, None, :]
        batch = torch.arange(n)[:, None, None]
        return padded.permute(0, 2, 3, 1)[batch, rows, cols].permute(0, 3, 1, 2)


class FormerFirstConv(nn.Conv2d):
    """The backbone's first convolution as it was: pixels mapped to ``[-0.5, 0.5]`` elementwise, then
    the convolution (today's :class:`~dm1.nn.PixelConv2d` folds the map into the weights)."""

    def forward(self, images: Tensor) -> Tensor:
        pixels = images.float() / 255.0 if images.dtype == torch.uint8 else images
        return super().forward(pixels - 0.5)


def _former_first_conv(conv: nn.Conv2d) -> FormerFirstConv:
    former = FormerFirstConv(conv.in_channels, conv.out_channels, conv.kernel_size, stride=conv.stride)
    former.load_state_dict(conv.state_dict())
    return former


#: variant -> (the MeanFlow JVP path, today's random shift, today's first convolution, channels-last
#: convolutions, observation draws), one change at a time; the last changes the training (B / 2
#: observations, 2 draws each: the same flow rows)
VARIANTS = {
    "former": ("fused", False, False, False, 1),
    "split": ("split", False, False, False, 1),
    "split_shift": ("split", True, False, False, 1),
    "split_shift_pixelconv": ("split", True, True, False, 1),
    "today": ("split", True, True, True, 1),
    "today_draws2": ("split", True, True, True, 2),
}


def _contiguous_forward(backbone: nn.Module):
    """The CNN's forward as it was: its convolutions on contiguous (channels-first) frames."""
    return lambda images: backbone.conv(images).flatten(2).transpose(1, 2)


def _replay_buffer(spec, batch_size: int) -> TensorDictReplayBuffer:
    steps = DEMOS * DEMO_STEPS
    generator = torch.Generator().manual_seed(0)
    images = {
        f"{camera}_image": torch.randint(
            0, 256, (steps, 3, spec.image_size, spec.image_size), dtype=torch.uint8, generator=generator
        )
        for camera in spec.cameras
    }
    frames = TensorDict(
        {
            "observation": torch.rand(steps, spec.obs_dim) * 2 - 1,
            "action": torch.rand(steps, spec.action_dim) * 2 - 1,
            **images,
        },
        [steps],
    )
    records = chunk_indices(torch.full((DEMOS,), DEMO_STEPS), spec.chunk_len, spec.obs_horizon)
    buffer = TensorDictReplayBuffer(
        storage=TensorStorage(records),
        sampler=RandomSampler(),
        batch_size=batch_size,
        transform=GatherChunks(frames),
    )
    buffer.set_rng(torch.Generator().manual_seed(0))
    return buffer


def _trainer(recipe, spec, net: nn.Module, variant: str, batch_size: int) -> Trainer:
    """The recipe's trainer (AdamW, schedule, EMA) over a copy of ``net`` for ``variant``, on a replay
    buffer of ``batch_size / draws`` observations per batch."""
    jvp, shift, first_conv, channels_last, draws = VARIANTS[variant]
    net = copy.deepcopy(net)
    encoder = net.cond_embed
    if not shift:
        encoder.augment = FormerRandomShift(encoder.augment.pad)
    for backbone in encoder.backbones.values():
        if not first_conv:
            backbone.conv[0] = _former_first_conv(backbone.conv[0])
        if not channels_last:
            backbone.forward = _contiguous_forward(backbone)
    loss = objective(recipe.with_(options={"jvp": jvp, "observation_draws": draws}), net)
    buffer = _replay_buffer(spec, batch_size // draws)
    return Trainer(loss, buffer.sample, recipe.training, log=LogConfig(progress=False))


def test_image_step(benchmark):
    from timing import interleaved_medians, write_result

    threads = int(os.environ.get("DM1_BENCH_IMAGE_THREADS", "2"))
    rounds = int(os.environ.get("DM1_BENCH_IMAGE_ROUNDS", "20"))
    recipe = preset("mf_disp_image", "square")
    batch_size = int(os.environ.get("DM1_BENCH_IMAGE_BATCH", str(recipe.training.batch_size)))
    spec = policy_spec(recipe, {"obs_dim": get_task("square").observation_dim("image"), "action_dim": 7})
    torch.manual_seed(0)
    net = build_velocity_net(spec)
    with torch_threads(threads):
        steps = {variant: _trainer(recipe, spec, net, variant, batch_size).train_step for variant in VARIANTS}
        seconds = benchmark.pedantic(interleaved_medians, args=(steps, rounds), rounds=1, iterations=1)
    payload = {
        "what": "image Square recipe training step (mf_disp_image): replay-buffer batch, loss, backward, AdamW, schedule, EMA",
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
        "threads": threads,
        "batch": batch_size,
        "rounds": rounds,
        "seconds_per_step": seconds,
        "steps_per_s": {v: 1 / s for v, s in seconds.items()},
        "speedup_over_former": {v: seconds["former"] / s for v, s in seconds.items()},
    }
    write_result("image_step", payload)
    assert set(seconds) == set(VARIANTS)
