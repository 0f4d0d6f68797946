"""The plain-torch reference (``studies/plain_reference.py``) as the smallest independent version of
dm1's speed figures: policy latency RF(128)/MF(1) at batch 1, and the MeanFlow / ReFlow training-step
ratio at batch 256; interleaved medians, one thread.
Command: ``OMP_NUM_THREADS=1 python benchmarks/plain_reference_cost.py``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch

ROOT = Path(__file__).parents[1]
sys.path[:0] = [str(ROOT / "benchmarks"), str(ROOT / "studies")]
from plain_reference import Net, loss_fn, sample  # noqa: E402

from timing import interleaved_medians  # noqa: E402


def main() -> None:
    torch.set_num_threads(1)
    torch.manual_seed(0)
    net = Net(19, 4, 7).eval()
    obs = torch.randn(1, 19)
    with torch.no_grad():
        med = interleaved_medians(
            {"MF(1)": lambda: sample(net, obs, 1, "mf"), "RF(128)": lambda: sample(net, obs, 128, "rf")},
            rounds=15,
        )
    print(
        {k: round(v * 1e3, 3) for k, v in med.items()},
        "RF(128)/MF(1):",
        round(med["RF(128)"] / med["MF(1)"], 1),
    )
    net.train()
    obs, action = torch.randn(256, 19), torch.rand(256, 4, 7) * 2 - 1

    def step(method: str):
        def run() -> None:
            for p in net.parameters():
                p.grad = None
            loss_fn(net, obs, action, method).backward()

        return run

    med = interleaved_medians({"rf": step("rf"), "mf": step("mf")}, rounds=30)
    print(
        "step ms", {k: round(v * 1e3, 2) for k, v in med.items()}, "MF/RF:", round(med["mf"] / med["rf"], 2)
    )


if __name__ == "__main__":
    main()
