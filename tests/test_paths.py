"""``dm1.paths``: the linear path runs from the data (t = 0) to the noise (t = 1), and its time derivative
is the conditional velocity, per sample."""

from __future__ import annotations

import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dm1.paths import conditional_velocity, interpolate


@settings(deadline=None, max_examples=20)
@given(seed=st.integers(0, 2**31 - 1), batch=st.integers(1, 5))
def test_the_path_joins_data_to_noise_and_moves_at_the_conditional_velocity(seed, batch):
    gen = torch.Generator().manual_seed(seed)
    action, noise = torch.randn(batch, 4, 7, generator=gen), torch.randn(batch, 4, 7, generator=gen)
    assert torch.equal(interpolate(action, noise, torch.zeros(batch)), action)
    assert torch.equal(interpolate(action, noise, torch.ones(batch)), noise)
    t = torch.rand(batch, generator=gen, dtype=torch.float64)
    _, dx_dt = torch.func.jvp(
        lambda tt: interpolate(action.double(), noise.double(), tt),
        (t,),
        (torch.ones(batch, dtype=torch.float64),),
    )
    torch.testing.assert_close(dx_dt, conditional_velocity(action, noise).double())


def test_each_sample_moves_along_its_own_time():
    action, noise = torch.zeros(2, 1, 1), torch.ones(2, 1, 1)
    assert interpolate(action, noise, torch.tensor([0.25, 0.75])).flatten().tolist() == [0.25, 0.75]
