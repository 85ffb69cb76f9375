"""Selected cells read from descriptors give each strategy's loss and gradients, as its forward on bands."""

from __future__ import annotations

import pytest
import torch

import zoo
from ssdm_lightning.strategies import STRATEGIES, ContrastiveDP, Supervised, numba_available
from ssdm_lightning.strategies._band import column_band
from ssdm_lightning.strategies._maxima import band_maxima

BACKENDS = ["torch"] + (["numba"] if numba_available() else [])


def _descriptors(lines: int, feats: int, width: int, seed: int) -> list[torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(3):
        x = torch.nn.functional.normalize(torch.randn(lines, feats, width, generator=gen, dtype=torch.float64), dim=1)
        out.append(x.requires_grad_())
    return out


def _run(strategy, metric, descriptors, max_disparity, gt, fast: bool):
    ref, pos, neg = descriptors
    pairs = {"ref_pos": (ref, pos), "ref_neg": (ref, neg), "neg_pos": (neg, pos)}
    disparity, valid = gt
    if fast:
        with torch.no_grad():
            bands = [metric.similarity(a, b, max_disparity) for a, b in pairs.values()]
        terms = strategy.select(*bands, disparity=disparity, valid=valid)
        out = terms.loss(lambda band, line, i, d: metric.cell_similarity(*pairs[band], line, i, d))
    else:
        bands = [metric.similarity(a, b, max_disparity) for a, b in pairs.values()]
        out = strategy(*bands, disparity=disparity, valid=valid)
    grads = torch.autograd.grad(out.loss, descriptors, allow_unused=True)
    return out, [torch.zeros_like(x) if g is None else g for x, g in zip(descriptors, grads)]


@pytest.mark.parametrize("name", sorted(STRATEGIES))
@pytest.mark.parametrize("width, max_disparity, seed", [(30, 12, 0), (17, 16, 1), (40, 20, 2)])
def test_selected_cells_give_the_forward_loss_and_gradients(name, width, max_disparity, seed):
    metric = zoo.get_model("mccnn_fst")  # only its (cos + 1) / 2 similarity is used
    descriptors = _descriptors(4, 6, width, seed)
    gen = torch.Generator().manual_seed(seed + 10)
    gt = (
        torch.rand(4, width, generator=gen, dtype=torch.float64) * max_disparity,
        torch.rand(4, width, generator=gen) < 0.8,
    )
    make = (lambda: Supervised(seed=3)) if name == "supervised" else STRATEGIES[name]
    dense, dense_grads = _run(make(), metric, descriptors, max_disparity, gt, fast=False)
    fast, fast_grads = _run(make(), metric, descriptors, max_disparity, gt, fast=True)
    torch.testing.assert_close(fast.loss, dense.loss, rtol=1e-9, atol=1e-12)
    assert float(dense.loss) > 0  # the comparison means something
    for a, b in zip(fast_grads, dense_grads):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-12)
    for key, value in dense.diagnostics.items():
        if isinstance(value, torch.Tensor) and value.dim() == 0:
            # (the dense occluded_share is a float32 quotient)
            torch.testing.assert_close(fast.diagnostics[key].double(), value.double(), rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("radius, occlusion, edge", [(0, 1, 0), (2, 1, 0), (1, 3, 0), (4, 2, 0), (2, 1, 3), (0, 2, 1)])
def test_contrastive_dp_cells_with_holes_and_blocked_lines(backend, radius, occlusion, edge):
    metric = zoo.get_model("mccnn_fst")
    ref, pos, _ = _descriptors(3, 5, 25, seed=radius * 7 + occlusion)
    with torch.no_grad():
        band = metric.similarity(ref, pos, 6)
    band = band.clone()
    band[0, 10:12, 2:5] = float("-inf")  # a hole the path must go around
    band[2, 7, :] = float("-inf")  # a row nothing can cross: no path in this line
    strategy = ContrastiveDP(0.3, radius, occlusion, backend=backend, edge_radius=edge, edge_jump=1)
    dense = strategy(band.clone().requires_grad_())
    terms = strategy.select(band)
    values = lambda b, line, i, d: band[line, i, d]  # noqa: E731
    torch.testing.assert_close(terms.loss(values).loss, dense.loss.detach(), rtol=1e-6, atol=1e-7)
    assert all(int((s.line == 2).sum()) == 0 for s in terms.sets)


@pytest.mark.parametrize("backend", BACKENDS)
def test_band_maxima_outside_intervals(backend):
    gen = torch.Generator().manual_seed(4)
    batch, width, n_disp = 2, 15, 5
    band = torch.rand(batch, width, n_disp, generator=gen)
    band = band.masked_fill(torch.arange(width)[:, None] < torch.arange(n_disp)[None, :], float("-inf"))
    lo = torch.randint(-1, n_disp, (batch, width), generator=gen)
    hi = lo + torch.randint(-1, 3, (batch, width), generator=gen)
    row_v, row_d, col_v, col_d = band_maxima(band, lo, hi, hi - 1, hi, backend=backend)
    col = column_band(band)
    for b in range(batch):
        for k in range(width):
            allowed = [d for d in range(n_disp) if not lo[b, k] <= d <= hi[b, k] and band[b, k, d] > float("-inf")]
            best = max(allowed, key=lambda d: float(band[b, k, d]), default=None)
            assert float(row_v[b, k]) == (float(band[b, k, best]) if best is not None else float("-inf"))
            if best is not None:
                assert int(row_d[b, k]) == best
            allowed = [d for d in range(n_disp) if not hi[b, k] - 1 <= d <= hi[b, k] and col[b, k, d] > float("-inf")]
            best = max(allowed, key=lambda d: float(col[b, k, d]), default=None)
            assert float(col_v[b, k]) == (float(col[b, k, best]) if best is not None else float("-inf"))
            if best is not None:
                assert int(col_d[b, k]) == best
