"""Per-stage policy latency, as the paper's Table 4: preprocessing, encoder, sampler by NFE, total.

Configurations MF(1), MF(5), SC(32), RF(128); low-dim (obs 19, the recipes' net: width 256, depth 3) and
image (one 84x84 camera + 9-d proprioception, ViT embed 128; ``image_can``: the image Can recipe's two
cameras and CNNs; ``image_can_vit``: the same with the ViTs it had before). One observation per call, one torch thread, interleaved medians. Rows:

- ``net forward``: one velocity-network evaluation on tensors (condition encoder, both time
  embeddings, trunk: ``velocity_from_features(x, time_features(r, t), cond_embed(obs))``), the unit
  the 1-NFE targets are stated in;
- ``policy MF(1)``: :class:`~dm1.nn.FlowPolicy` on a normalised observation TensorDict (the eval loop);
- ``deployed MF(1)``: :class:`~dm1.deploy.DeployablePolicy`, raw observation -> normalised -> 1
  evaluation -> de-normalised chunk; ``exported MF(1)``: its ``torch.export`` program;
  ``compiled MF(1)``: that program compiled by AOTInductor (:func:`~dm1.deploy.compile_program`);
- ``deployed RF(128)``: the same deployed form with ReFlow's 128 Euler steps (the lean path on both
  sides of the ratio);
- ``total X``: normalising the raw TensorDict, then the policy with sampler X.

Targets (issue 11): policy and deployed MF(1) <= 1.10x net forward; deployed RF(128)/MF(1) >= 120x
low-dim and >= 25x image. Command:
``.venv/bin/python -m pytest benchmarks/test_latency_stages.py -s`` ->
``benchmarks/out/latency_stages_{low_dim,image}.json``.
"""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from dm1.data.normalize import MinMaxNormalizer
from dm1.deploy import DeployablePolicy, compile_program, export_policy
from dm1.nn import PolicySpec, VelocityNetConfig, build_policy
from dm1.recipe.presets import preset
from dm1.samplers import SAMPLERS
from timing import interleaved_medians, write_result

CONFIGS = {
    "MF(1)": ("meanflow", 1),
    "MF(5)": ("meanflow", 5),
    "SC(32)": ("shortcut", 32),
    "RF(128)": ("euler", 128),
}
SETUPS = {
    "low_dim": {"obs_dim": 19, "cameras": []},
    "image": {"obs_dim": 9, "cameras": ["robot0_eye_in_hand"], "image_size": 84},
    # the cheaper patchify (36 patches, 32-channel stem), measured on image Lift in studies/findings.md
    "image_s32x3": {
        "obs_dim": 9,
        "cameras": ["robot0_eye_in_hand"],
        "image_size": 84,
        "net": VelocityNetConfig(vit_stem=32, vit_stride=3),
    },
    # the image Can recipe's network (agentview + eye-in-hand, a CNN each), as its preset builds it
    "image_can": {
        "obs_dim": 9,
        "cameras": ["agentview", "robot0_eye_in_hand"],
        "image_size": 84,
        "net": preset("mf_disp_image", "can").policy,
    },
    # the network the image Can recipe had before its CNN: a 36-patch ViT per camera
    "image_can_vit": {
        "obs_dim": 9,
        "cameras": ["agentview", "robot0_eye_in_hand"],
        "image_size": 84,
        "net": VelocityNetConfig(vit_stem=32, vit_stride=3),
    },
}
#: issue 11's deployed RF(128)/MF(1) targets; the two-camera setup is measured against none
RF_OVER_MF_TARGETS = {"low_dim": 120, "image": 25, "image_s32x3": 25}


def _raw_observation(setup: dict) -> TensorDict:
    data = {"observation": torch.randn(1, setup["obs_dim"]) * 3}
    for camera in setup["cameras"]:
        data[f"{camera}_image"] = torch.randint(0, 256, (1, 3, 84, 84), dtype=torch.uint8)
    return TensorDict(data, [])


def _stages(setup_name: str, tmp_dir) -> dict[str, float]:
    setup = SETUPS[setup_name]
    torch.manual_seed(0)
    spec = PolicySpec(chunk_len=4, action_dim=7, **setup)
    policy = build_policy(spec).eval()
    net = policy.velocity_net
    normalizer = MinMaxNormalizer(
        {
            "observation": (-torch.ones(setup["obs_dim"]) * 5, torch.ones(setup["obs_dim"]) * 5),
            "action": (-torch.ones(7), torch.ones(7)),
        }
    )
    raw = _raw_observation(setup)
    prepared = normalizer.normalize(raw.clone(), ["observation"]).reshape(-1)
    encoded = net.encode(prepared.clone())

    def sampler_fn(kind, k):
        sampler_obj = SAMPLERS[kind](k)
        return lambda: sampler_obj(encoded.clone(), net, action_shape=(4, 7))

    obs_tensors = [prepared[k] for k in net.obs_keys]
    x, t, r = torch.randn(1, 4, 7), torch.ones(1), torch.zeros(1)
    mf1 = build_policy(PolicySpec(chunk_len=4, action_dim=7, **setup), net).eval()
    deployed = DeployablePolicy(mf1, normalizer)
    rf128 = build_policy(PolicySpec(chunk_len=4, action_dim=7, sampler="euler", nfe=128, **setup), net)
    deployed_rf = DeployablePolicy(rf128.eval(), normalizer)
    raw_obs = {k: v.unsqueeze(0) for k, v in raw.items()}
    program = export_policy(mf1, normalizer, PolicySpec(chunk_len=4, action_dim=7, **setup))
    exported = program.module()
    compiled = torch._inductor.aoti_load_package(
        str(compile_program(program, tmp_dir / f"policy_{setup_name}_aoti.pt2"))
    )
    fns = {
        "net forward": lambda: net.velocity_from_features(
            x, net.time_features(r, t), net.cond_embed(*obs_tensors)
        ),
        "policy MF(1)": lambda: mf1(prepared.clone()),
        "deployed MF(1)": lambda: deployed(raw_obs, torch.randn(1, 4, 7)),
        "deployed RF(128)": lambda: deployed_rf(raw_obs, torch.randn(1, 4, 7)),
        "exported MF(1)": lambda: exported(raw_obs, torch.randn(1, 4, 7)),
        "compiled MF(1)": lambda: compiled(raw_obs, torch.randn(1, 4, 7)),
        "prep": lambda: normalizer.normalize(raw.clone(), ["observation"]),
        "encoder": lambda: net.encode(prepared.clone()),
    }
    for name, (kind, k) in CONFIGS.items():
        fns[f"sampler {name}"] = sampler_fn(kind, k)
        total_policy = build_policy(
            PolicySpec(chunk_len=4, action_dim=7, sampler=kind, nfe=k, **setup), net
        ).eval()
        fns[f"total {name}"] = lambda p=total_policy: p(normalizer.normalize(raw.clone(), ["observation"]))
    with torch.no_grad():
        med = interleaved_medians(fns, rounds=15 if setup_name == "low_dim" else 7)
    return {k: v * 1e3 for k, v in med.items()}


@pytest.mark.parametrize("setup", list(SETUPS))
def test_latency_per_stage(setup, threads, tmp_path):
    ms = _stages(setup, tmp_path)
    ratios = {
        "policy MF(1)/net forward": ms["policy MF(1)"] / ms["net forward"],
        "deployed MF(1)/net forward": ms["deployed MF(1)"] / ms["net forward"],
        "exported MF(1)/net forward": ms["exported MF(1)"] / ms["net forward"],
        "compiled MF(1)/net forward": ms["compiled MF(1)"] / ms["net forward"],
        "RF(128)/MF(1)": ms["total RF(128)"] / ms["total MF(1)"],
        "deployed RF(128)/MF(1)": ms["deployed RF(128)"] / ms["deployed MF(1)"],
        "SC(32)/MF(1)": ms["total SC(32)"] / ms["total MF(1)"],
        "MF(5)/MF(1)": ms["total MF(5)"] / ms["total MF(1)"],
        "encoder share of total MF(1)": ms["encoder"] / ms["total MF(1)"],
    }
    write_result(
        f"latency_stages_{setup}", {"threads": threads, "setup": setup, "median_ms": ms, "ratios": ratios}
    )
    assert ratios["RF(128)/MF(1)"] > ratios["SC(32)/MF(1)"] > ratios["MF(5)/MF(1)"] > 1
    assert ratios["policy MF(1)/net forward"] <= 1.10
    assert ratios["deployed MF(1)/net forward"] <= 1.10
    if setup in RF_OVER_MF_TARGETS:
        assert ratios["deployed RF(128)/MF(1)"] >= RF_OVER_MF_TARGETS[setup]
