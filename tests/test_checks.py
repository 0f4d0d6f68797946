"""dm1.utils.checks: the range checks' messages, and that values in range pass."""

import math
import re

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dm1.utils.checks import check_at_least, check_range, check_real


@pytest.mark.parametrize(
    ("value", "kwargs", "message"),
    [
        (0, {"low": 1}, "x must be >= 1, got 0"),
        (0, {"low": 0, "low_inclusive": False}, "x must be > 0, got 0"),
        (3, {"high": 2}, "x must be <= 2, got 3"),
        (2, {"high": 2, "high_inclusive": False}, "x must be < 2, got 2"),
        (1.5, {"low": 0, "high": 1, "high_inclusive": False}, "x must be in [0, 1), got 1.5"),
        (-0.5, {"low": 0, "high": 1}, "x must be in [0, 1], got -0.5"),
        (0, {"low": 0, "high": 1, "low_inclusive": False}, "x must be in (0, 1], got 0"),
        (float("nan"), {"low": 0, "high": 1}, "x must be in [0, 1], got nan"),
        (float("nan"), {"low": 0, "finite": True}, "x must be finite and >= 0, got nan"),
        (float("inf"), {"low": 0, "finite": True}, "x must be finite and >= 0, got inf"),
        (-1.0, {"low": 0, "low_inclusive": False, "finite": True}, "x must be finite and > 0, got -1.0"),
        (0, {"low": 1, "integer": True}, "x must be an integer >= 1, got 0"),
        (2.0, {"low": 1, "integer": True}, "x must be an integer >= 1, got 2.0"),
        ("3", {"low": 1, "integer": True}, "x must be an integer >= 1, got '3'"),
        (True, {"low": 0, "integer": True}, "x must be an integer >= 0, got True"),
        (0, {"low": 1, "none_ok": True}, "x must be >= 1 or None, got 0"),
        (
            1,
            {"low": 0, "high": 1, "high_inclusive": False, "none_ok": True},
            "x must be in [0, 1) or None, got 1",
        ),
        (5, {"low": 1, "high": 4, "high_name": "chunk_len"}, "x must be in [1, chunk_len=4], got 5"),
        (0, {"low": 0, "low_inclusive": False, "suffix": "seconds"}, "x must be > 0 seconds, got 0"),
        (
            0.0,
            {"low": 0, "low_inclusive": False, "suffix": "seconds", "none_ok": True},
            "x must be > 0 seconds or None, got 0.0",
        ),
        (0.1, {"low": 0, "high": 0.05, "suffix": "m"}, "x must be in [0, 0.05] m, got 0.1"),
    ],
)
def test_check_range_messages(value, kwargs, message):
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        check_range("x", value, **kwargs)


@settings(max_examples=50, deadline=None)
@given(st.floats(min_value=0, max_value=1, exclude_max=True))
def test_check_range_passes_values_in_range(value):
    check_range("x", value, low=0, high=1, high_inclusive=False, finite=True)
    check_range("x", value, low=0, high=1, none_ok=True)
    check_range("x", value, low=-1, low_inclusive=False)


@settings(max_examples=50, deadline=None)
@given(st.integers(min_value=1, max_value=10**6))
def test_check_range_passes_integers_in_range(value):
    check_range("x", value, low=1, integer=True)
    check_range("x", value, low=1, high=value, high_name="n")


def test_check_range_none():
    check_range("x", None, low=1, none_ok=True)
    with pytest.raises(TypeError):
        check_range("x", None, low=1)


def test_check_at_least():
    class Config:
        a, b, c = 1, 0, None

    check_at_least(Config, ("a", "c"))
    check_at_least(Config, ("b",), 0)
    with pytest.raises(ValueError, match=r"^b must be >= 1, got 0$"):
        check_at_least(Config, ("a", "b"))


def test_check_real():
    assert check_real("w", 2) == 2.0 and isinstance(check_real("w", 2), float)
    assert check_real("w", 0) == 0.0
    with pytest.raises(ValueError, match=r"^w must be finite and > 0, got 0.0$"):
        check_real("w", 0, positive=True)
    with pytest.raises(ValueError, match=r"^w must be finite and >= 0, got nan$"):
        check_real("w", math.nan)
    with pytest.raises(TypeError, match=r"^w must be a real number, got bool True$"):
        check_real("w", True)
    with pytest.raises(TypeError, match=r"^w must be a real number, got str '1'$"):
        check_real("w", "1")


def test_nested_tensors_walks_a_checkpoint_in_a_fixed_order():
    import torch

    from dm1.utils.digest import nested_tensors

    a, b, c = torch.zeros(1), torch.ones(2), torch.arange(3)
    state = {"step": 3, "model": {"w": b, "b": a}, "rng": [c, "x", (a,)]}
    assert [(path, t.shape) for path, t in nested_tensors(state)] == [
        ("/model/b", a.shape),
        ("/model/w", b.shape),
        ("/rng/0", c.shape),
        ("/rng/2/0", a.shape),
    ]
