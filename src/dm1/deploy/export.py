"""Deployment export: a trained policy, normaliser included, as a ``torch.export`` program.

:class:`DeployablePolicy` is the whole policy call as one tensor function,

    raw observation {obs_key: tensor} + noise [B, H, A] -> action chunk [B, H, A]

in the env's units: the observation is normalised (one multiply-add, :meth:`MinMaxNormalizer.affine`),
encoded, integrated over the sampler's ``K`` steps from ``noise`` (``t = 1``) and the action
de-normalised. The sampling noise is an input, so the program is deterministic given it (a robot loop
draws ``torch.randn(B, H, A)`` per call; a test passes the same noise to both sides).

:func:`export_policy` traces it with :func:`torch.export.export` (the batch dimension dynamic) and
:func:`save_program` writes it with :func:`torch.export.save`; the file carries its example inputs
(``program.example_inputs``) and an ``io.json`` entry naming every input with its shape and dtype.
Loading needs plain ``torch`` only::

    program = torch.export.load("policy.pt2")
    (observation, noise), _ = program.example_inputs   # {"observation": [B, T_obs, obs_dim], ...}, [B, H, A]
    action = program.module()(observation, noise)        # [B, H, A], env units

Command line: ``python -m dm1.deploy --checkpoint runs/demo/checkpoint.pt --out policy.pt2``
(``--nfe K`` to export another step count; ``--aoti policy_aoti.pt2`` also compiles it ahead of time
with AOTInductor, :func:`compile_program`, the fast form). See ``docs/deploy.md``.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import tempfile
from pathlib import Path

import torch
from torch import Tensor, nn

from dm1.cli.types import add_memory_budget_flag, at_least
from dm1.data.normalize import MinMaxNormalizer
from dm1.nn import FlowPolicy, PolicySpec
from dm1.utils.atomic import atomic_path, check_writable

__all__ = [
    "IO_ENTRY",
    "DeployablePolicy",
    "compile_program",
    "example_inputs",
    "export_policy",
    "main",
    "max_export_error",
    "read_io",
    "save_program",
]

#: name of the JSON entry (inputs, output, spec) inside a saved program's extra files
IO_ENTRY = "io.json"


class DeployablePolicy(nn.Module):
    """``forward(observation, noise) -> action``: normalise, sample ``policy.nfe`` steps, de-normalise.

    A frozen snapshot of ``policy`` (eval mode; the time features of its sampler's steps are copied in),
    built for export and for callers that want the policy as a plain tensor function.

    Args:
        policy: a :class:`~dm1.nn.FlowPolicy` over a :class:`~dm1.nn.FlowVelocityNet`.
        normalizer: statistics of ``"observation"`` and ``"action"`` (``None``: the policy already
            works in env units). Observation keys without statistics (camera images, uint8) pass as they are.

    Inputs: ``observation``, a dict with one tensor per ``policy.in_keys`` entry, batch ``[B]``
    (``"observation"`` ``[B, T_obs, obs_dim]`` float32, ``"<camera>_image"`` ``[B, T_obs, 3, S, S]``
    uint8), and ``noise`` ``[B, H, A]``. Output ``[B, H, A]``.
    """

    def __init__(self, policy: FlowPolicy, normalizer: MinMaxNormalizer | None = None) -> None:
        super().__init__()
        if not policy.samples_at_tensor_level:
            raise TypeError(
                f"DeployablePolicy needs a FlowVelocityNet with its own forward, got "
                f"{type(policy.velocity_net).__name__}"
            )
        self.policy = policy.eval()
        self.in_keys = list(policy.in_keys)
        self.normalized_keys = [
            key for key in self.in_keys if normalizer is not None and key in normalizer.keys
        ]
        for i, key in enumerate(self.normalized_keys):
            scale, offset = normalizer.affine(key)
            self.register_buffer(f"obs_scale_{i}", scale)
            self.register_buffer(f"obs_offset_{i}", offset)
        self.denormalize = normalizer is not None and "action" in normalizer.keys
        if self.denormalize:
            scale, offset = normalizer.affine("action", inverse=True)
            self.register_buffer("action_scale", scale)
            self.register_buffer("action_offset", offset)
        self.register_buffer("time_features", torch.stack(policy.step_time_features()))

    def forward(self, observation: dict[str, Tensor], noise: Tensor) -> Tensor:
        missing = [key for key in self.in_keys if key not in observation]
        if missing:
            raise KeyError(f"observation lacks {missing}; the policy reads {self.in_keys}")
        inputs = dict(observation)
        for i, key in enumerate(self.normalized_keys):
            scale, offset = getattr(self, f"obs_scale_{i}"), getattr(self, f"obs_offset_{i}")
            inputs[key] = torch.addcmul(offset, inputs[key], scale)
        action = self.policy.sample(
            *(inputs[key] for key in self.in_keys), noise=noise, time_features=self.time_features
        )
        if self.denormalize:
            action = torch.addcmul(self.action_offset, action, self.action_scale)
        return action


def example_inputs(
    policy: FlowPolicy, spec: PolicySpec, batch: int = 2, seed: int = 0
) -> tuple[dict[str, Tensor], Tensor]:
    """Random ``(observation dict, noise)`` of batch ``batch``: ``policy.in_keys`` with ``spec``'s shapes
    (low-dim entries ~N(0, 3^2), images uniform uint8)."""
    generator = torch.Generator().manual_seed(seed)
    observation = {}
    for key in policy.in_keys:
        if key == "observation":
            observation[key] = 3 * torch.randn(batch, spec.obs_horizon, spec.obs_dim, generator=generator)
        else:
            size = (batch, spec.obs_horizon, 3, spec.image_size, spec.image_size)
            observation[key] = torch.randint(0, 256, size, generator=generator, dtype=torch.uint8)
    return observation, torch.randn(batch, spec.chunk_len, spec.action_dim, generator=generator)


def export_policy(
    policy: FlowPolicy, normalizer: MinMaxNormalizer | None, spec: PolicySpec, batch: int = 2
) -> torch.export.ExportedProgram:
    """``torch.export`` of :class:`DeployablePolicy` with a dynamic batch dimension; inputs
    ``(observation dict, noise)``, example inputs of batch ``batch``."""
    module = DeployablePolicy(policy, normalizer)
    observation, noise = example_inputs(policy, spec, batch)
    batch_dim = torch.export.Dim("batch", min=1, max=4096)
    dynamic = ({key: {0: batch_dim} for key in observation}, {0: batch_dim})
    with torch.no_grad():
        return torch.export.export(module, (observation, noise), dynamic_shapes=dynamic)


def io_description(spec: PolicySpec, program: torch.export.ExportedProgram) -> dict:
    """What :data:`IO_ENTRY` holds: each input's name (the observation dict's keys, then ``noise``), shape
    (``"B"`` for the batch) and dtype, the output, ``execution`` (``chunk_len`` and the ``act_steps`` to run
    before re-planning, resolved: the spec's ``None`` means the whole chunk), and the policy spec."""
    (observation, noise), _ = program.example_inputs
    inputs = [
        {"name": name, "shape": ["B", *tensor.shape[1:]], "dtype": str(tensor.dtype).removeprefix("torch.")}
        for name, tensor in [*observation.items(), ("noise", noise)]
    ]
    output = {"name": "action", "shape": ["B", spec.chunk_len, spec.action_dim], "dtype": "float32"}
    execution = {"chunk_len": spec.chunk_len, "act_steps": spec.act_steps or spec.chunk_len}
    return {
        "inputs": inputs,
        "output": output,
        "execution": execution,
        "units": "env (de-normalised)",
        "spec": spec.to_dict(),
    }


def save_program(program: torch.export.ExportedProgram, spec: PolicySpec, path: str | os.PathLike) -> Path:
    """Atomically write ``program`` with its example inputs and :data:`IO_ENTRY` to ``path``."""
    path = Path(path)
    buffer = io.BytesIO()
    torch.export.save(
        program, buffer, extra_files={IO_ENTRY: json.dumps(io_description(spec, program), indent=2)}
    )
    with atomic_path(path) as tmp:
        tmp.write_bytes(buffer.getvalue())
    return path


def compile_program(program: torch.export.ExportedProgram, path: str | os.PathLike) -> Path:
    """Compile ``program`` ahead of time with AOTInductor into the package ``path`` (``.pt2``), written
    atomically; load it with ``torch._inductor.aoti_load_package(path)`` (plain ``torch``; the compiled
    code is for this machine's CPU architecture, or the GPU it was built on) and call it like the program.

    Needs a C++ compiler where it is compiled (not where it runs); takes about 30 s for the low-dim policy.
    """
    path = Path(path)
    if path.suffix != ".pt2":
        raise ValueError(f"{path}: an AOTInductor package must end in .pt2")
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=path.parent, prefix=f".{path.name}.") as tmp:
        built = torch._inductor.aoti_compile_and_package(program, package_path=str(Path(tmp) / path.name))
        os.replace(built, path)
    return path


def read_io(path: str | os.PathLike) -> dict:
    """The :data:`IO_ENTRY` of a saved program (``torch.export.load(path, extra_files=...)``)."""
    extra = {IO_ENTRY: ""}
    torch.export.load(str(path), extra_files=extra)
    return json.loads(extra[IO_ENTRY])


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dm1-export", description="Export a trained dm1 policy as a torch.export program."
    )
    parser.add_argument("--checkpoint", required=True, help="training checkpoint (dm1.eval.load_policy)")
    parser.add_argument("--out", required=True, help="program path, e.g. policy.pt2")
    parser.add_argument("--nfe", type=at_least(1), default=None, help="steps to export (default: the spec's)")
    parser.add_argument(
        "--check", type=at_least(0), default=8, help="random observations compared with the eager policy"
    )
    parser.add_argument(
        "--aoti",
        default=None,
        metavar="PATH",
        help="also compile the program with AOTInductor into this .pt2 package (fast; needs a C++ compiler)",
    )
    add_memory_budget_flag(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.aoti is not None and not args.aoti.endswith(".pt2"):
        parser.error(f"--aoti: an AOTInductor package must end in .pt2, got {args.aoti}")
    from dm1.cli.errors import one_line_errors
    from dm1.eval import NonFiniteActionError, load_policy

    with one_line_errors("dm1-export"):
        check_writable(Path(args.out).parent, "--out program")
        if args.aoti is not None:
            check_writable(Path(args.aoti).parent, "--aoti package")
        loaded = load_policy(args.checkpoint)
    if args.nfe is not None:
        loaded.policy.nfe = args.nfe
    program = export_policy(loaded.policy, loaded.normalizer, loaded.spec)
    with one_line_errors("dm1-export"):
        try:
            error = max_export_error(program, loaded.policy, loaded.normalizer, loaded.spec, args.check)
        except NonFiniteActionError as err:
            from dm1.train.checkpoint import CheckpointError

            raise CheckpointError(f"{args.checkpoint}: {err}; nothing was written") from None
    save_program(program, loaded.spec, args.out)
    if args.aoti is not None:
        compile_program(program, args.aoti)
        print(f"wrote {args.aoti}: AOTInductor package (torch._inductor.aoti_load_package)")
    print(
        f"wrote {args.out}: {loaded.spec.method} on {loaded.spec.task}, {loaded.policy.nfe} NFE, inputs "
        f"{loaded.policy.in_keys} + noise; max |exported - eager| over {args.check} batches: {error:.2e}"
    )
    return 0


def max_export_error(
    program: torch.export.ExportedProgram,
    policy: FlowPolicy,
    normalizer: MinMaxNormalizer | None,
    spec: PolicySpec,
    batches: int,
    batch: int = 3,
) -> float:
    """Largest ``|program - eager|`` over ``batches`` random batches; the eager side runs the
    TensorDict policy on normalised observations and de-normalises (:meth:`MinMaxNormalizer.normalize`).

    Raises :class:`~dm1.eval.NonFiniteActionError` when either side gives a non-finite action (a
    difference of NaN would otherwise vanish from the maximum)."""
    from tensordict import TensorDict

    from dm1.eval.finite import NonFiniteActionError

    exported, worst = program.module(), 0.0
    for i in range(batches):
        observation, noise = example_inputs(policy, spec, batch, seed=i + 1)
        td = TensorDict(dict(observation), [batch])
        if normalizer is not None:
            td = normalizer.normalize(td, [k for k in policy.in_keys if k in normalizer.keys])
        eager = policy.sample(*(td[k] for k in policy.in_keys), noise=noise)
        if normalizer is not None:
            eager = normalizer.denormalize_tensor("action", eager)
        out = exported(observation, noise)
        for side, actions in (("exported program", out), ("eager policy", eager)):
            if not torch.isfinite(actions).all():
                raise NonFiniteActionError(f"the {side} gives non-finite actions on check batch {i}")
        worst = max(worst, (out - eager).abs().max().item())
    return worst


if __name__ == "__main__":
    raise SystemExit(main())
