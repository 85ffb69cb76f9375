"""Helpers of the strategy tests: random banded similarities (the brute-force references are in _bruteforce.py)."""

import pytest
import torch


def random_band(batch: int, width: int, max_disp: int, seed: int, holes: float = 0.0, dtype=torch.float64):
    """Random banded similarity with -inf outside the image and, optionally, random -inf holes."""
    g = torch.Generator().manual_seed(seed)
    s = torch.rand(batch, width, max_disp + 1, generator=g, dtype=dtype)
    i = torch.arange(width)[:, None]
    d = torch.arange(max_disp + 1)[None]
    s = s.masked_fill(i < d, float("-inf"))
    if holes:
        s = s.masked_fill(torch.rand(s.shape, generator=g, dtype=dtype) < holes, float("-inf"))
    return s


@pytest.fixture
def band_factory():
    return random_band
