import pytest
import torch
import torch.nn.functional as F
from _bruteforce import best_mean, is_valid_path
from conftest import random_band

from ssdm_lightning.strategies import max_mean_path, numba_available, solve_max_mean_path
from ssdm_lightning.strategies._band import box_neighbourhood, column_band, column_max
from zoo.similarity import band_to_dense

BACKENDS = ["torch"] + (["numba"] if numba_available() else [])
CASES = [(1, 0), (2, 1), (4, 0), (4, 3), (5, 2), (6, 5), (7, 3), (8, 0), (8, 4), (8, 7)]


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("width,max_disp", CASES)
@pytest.mark.parametrize("holes", [0.0, 0.2])
def test_max_mean_path_is_exact(backend, width, max_disp, holes):
    s = random_band(3, width, max_disp, seed=width * 31 + max_disp + int(holes * 10), holes=holes)
    res = solve_max_mean_path(s, backend)
    assert res.mask.shape == s.shape and res.mask.dtype == torch.bool
    for b in range(3):
        best = best_mean(s[b])
        if best == float("-inf"):
            assert not res.mask[b].any()
            continue
        assert is_valid_path(res.mask[b], s[b])
        assert float(s[b][res.mask[b]].mean()) == pytest.approx(best, abs=1e-10)
        assert float(res.mean[b]) == pytest.approx(best, abs=1e-10)


def test_greedy_best_average_is_not_enough():
    # best mean needs a detour through a low cell that a "best average so far" recursion refuses
    s = torch.full((1, 4, 2), float("-inf"), dtype=torch.float64)
    s[0, :, 0] = torch.tensor([0.5, 0.0, 1.0, 1.0])
    s[0, 1:, 1] = torch.tensor([0.6, 0.0, 0.0])
    assert float(solve_max_mean_path(s, "torch").mean[0]) == pytest.approx(best_mean(s[0]))


@pytest.mark.skipif(not numba_available(), reason="numba not installed")
def test_torch_and_numba_agree():
    s = random_band(4, 60, 20, seed=3, holes=0.05, dtype=torch.float32)
    a = solve_max_mean_path(s, "torch")
    b = solve_max_mean_path(s, "numba")
    torch.testing.assert_close(a.mean, b.mean, rtol=0, atol=1e-9)
    assert torch.equal(a.mask, b.mask)


def test_no_path_gives_empty_mask():
    s = random_band(2, 5, 2, seed=0)
    s[1, 2, :] = float("-inf")  # row 2 blocked: nothing reaches the last row
    mask = max_mean_path(s, backend="torch")
    assert mask[0].any() and not mask[1].any()


def test_input_checks():
    with pytest.raises(ValueError, match="backend"):
        max_mean_path(random_band(1, 4, 1, 0), backend="cuda")
    with pytest.raises(ValueError, match=r"\(B, W, D\+1\)"):
        max_mean_path(torch.zeros(4, 2))
    with pytest.raises(ValueError, match="D\\+1 <= W"):
        max_mean_path(torch.zeros(1, 2, 3))


def test_column_band_round_trip_and_max():
    s = random_band(2, 7, 3, seed=1)
    dense = band_to_dense(s)
    torch.testing.assert_close(column_max(s), dense.amax(dim=1))
    col = column_band(s)
    for j in range(7):
        for d in range(4):
            want = dense[:, j + d, j] if j + d < 7 else torch.full((2,), float("-inf"), dtype=s.dtype)
            torch.testing.assert_close(col[:, j, d], want)


@pytest.mark.parametrize("radius", [0, 1, 2])
@pytest.mark.parametrize("width,max_disp", [(6, 0), (7, 3), (8, 7)])
def test_box_neighbourhood_matches_dense_dilation(radius, width, max_disp):
    g = torch.Generator().manual_seed(radius + width)
    mask = torch.rand(2, width, max_disp + 1, generator=g) < 0.15
    i = torch.arange(width)[:, None]
    mask &= i >= torch.arange(max_disp + 1)[None]
    dense = band_to_dense(torch.where(mask, 1.0, float("-inf")).double()) > 0
    dil = F.max_pool2d(dense[:, None].double(), 2 * radius + 1, stride=1, padding=radius)[:, 0] > 0
    want = torch.gather(dil, 2, (i - torch.arange(max_disp + 1)[None]).clamp(min=0).expand(2, -1, -1))
    want &= i >= torch.arange(max_disp + 1)[None]
    assert torch.equal(box_neighbourhood(mask, radius), want)
