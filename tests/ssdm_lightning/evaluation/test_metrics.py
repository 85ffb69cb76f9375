"""Metrics against numpy references, DDP-style state merging, empty images, names."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch

from ssdm_lightning.evaluation.metrics import (
    BadPixelRate,
    D1Error,
    DisparityErrors,
    EndPointError,
    bad_pixel_rate,
    d1_error,
    discontinuity_band,
    end_point_error,
    wta_disparity,
)


def _data(seed: int = 0, batch: int = 4, h: int = 7, w: int = 9):
    g = torch.Generator().manual_seed(seed)
    gt = torch.rand(batch, h, w, generator=g) * 80 + 1
    pred = gt + torch.randn(batch, h, w, generator=g) * 4
    mask = torch.rand(batch, h, w, generator=g) > 0.3
    return pred, gt, mask


def _np_rates(pred, gt, mask, kind, threshold=3.0):
    p, g, m = pred.numpy().astype(np.float64), gt.numpy().astype(np.float64), mask.numpy()
    err = np.abs(p - g)
    if kind == "bad":
        e = err > threshold
    elif kind == "d1":
        e = (err > 3) & (err > 0.05 * g)
    else:
        e = err
    per = [e[k][m[k]].mean() if m[k].any() else np.nan for k in range(len(p))]
    pooled = e[m].mean()
    return np.array(per), float(np.nanmean(per)), float(pooled)


@pytest.mark.parametrize("threshold", [1.0, 2.0, 3.0, 4.0])
def test_bad_pixel_rate_matches_numpy(threshold):
    pred, gt, mask = _data()
    per, mean, pooled = _np_rates(pred, gt, mask, "bad", threshold)
    np.testing.assert_allclose(bad_pixel_rate(pred, gt, mask, threshold).numpy(), per, rtol=1e-6)
    for reduction, ref in (("images", mean), ("pixels", pooled)):
        metric = BadPixelRate(threshold, reduction=reduction)
        metric.update(pred, gt, mask)
        assert float(metric.compute()) == pytest.approx(ref, rel=1e-6)


@pytest.mark.parametrize("kind,fn,cls", [("epe", end_point_error, EndPointError), ("d1", d1_error, D1Error)])
def test_epe_d1_match_numpy(kind, fn, cls):
    pred, gt, mask = _data(1)
    per, mean, pooled = _np_rates(pred, gt, mask, kind)
    np.testing.assert_allclose(fn(pred, gt, mask).numpy(), per, rtol=1e-5)
    for reduction, ref in (("images", mean), ("pixels", pooled)):
        metric = cls(reduction=reduction)
        metric.update(pred, gt, mask)
        assert float(metric.compute()) == pytest.approx(ref, rel=1e-5)


def test_d1_is_not_bad3():
    gt = torch.tensor([[[100.0, 10.0]]])
    pred = gt + 4.0  # 4 px: bad-3 both; D1 only where 4 > 5 % of gt (gt=10), not at gt=100 (5 px)
    mask = torch.ones_like(gt, dtype=torch.bool)
    assert float(bad_pixel_rate(pred, gt, mask)) == 1.0
    assert float(d1_error(pred, gt, mask)) == 0.5


@pytest.mark.parametrize("cls", [BadPixelRate, EndPointError, D1Error])
@pytest.mark.parametrize("reduction", ["images", "pixels"])
def test_split_states_merge_like_ddp(cls, reduction):
    """Two ranks' states summed (what dist_reduce_fx="sum" does) equal one pass over all images."""
    pred, gt, mask = _data(2, batch=6)
    whole = cls(reduction=reduction)
    whole.update(pred, gt, mask)
    ranks = [cls(reduction=reduction), cls(reduction=reduction)]
    ranks[0].update(pred[:2], gt[:2], mask[:2])
    ranks[1].update(pred[2:5], gt[2:5], mask[2:5])
    ranks[1].update(pred[5:], gt[5:], mask[5:])
    merged = cls(reduction=reduction)
    for name in ("error_sum", "pixel_count", "image_rate_sum", "image_count"):
        setattr(merged, name, getattr(ranks[0], name) + getattr(ranks[1], name))
        assert merged._reductions[name] is not None  # a sum reduction is registered for DDP
    merged._update_count = 1
    assert float(merged.compute()) == pytest.approx(float(whole.compute()), rel=1e-9)


def test_empty_image_is_nan_with_warning_and_left_out():
    pred, gt, mask = _data(3, batch=3)
    mask[1] = False
    with pytest.warns(RuntimeWarning, match="'b'"):
        out = bad_pixel_rate(pred, gt, mask, names=["a", "b", "c"])
    assert math.isnan(float(out[1])) and not torch.isnan(out[[0, 2]]).any()
    metric = BadPixelRate()
    metric.update(pred, gt, mask)
    expected = float(torch.nanmean(out))
    assert float(metric.compute()) == pytest.approx(expected, rel=1e-6)
    empty = EndPointError()
    empty.update(pred, gt, torch.zeros_like(mask))
    assert math.isnan(float(empty.compute()))


def test_size_mismatch_names_both_shapes():
    pred, gt, mask = _data()
    with pytest.raises(ValueError, match=r"\(4, 7, 9\).*\(4, 7, 8\)"):
        bad_pixel_rate(pred, gt[..., :8], mask)
    with pytest.raises(ValueError, match="gt"):
        BadPixelRate().update(pred, gt[..., :8], mask)


def test_stereo_metrics_names_and_values():
    pred, gt, mask = _data(4)
    nonocc = mask & (torch.rand(mask.shape, generator=torch.Generator().manual_seed(9)) > 0.2)
    sm = DisparityErrors("val")
    sm.update(pred, gt, mask, nonocc)
    out = sm.compute()
    assert list(out) == sm.names()
    assert "val/wta_error" in out and "val/bad3_all" in out and "val/epe_noc" in out and "val/d1_all" in out
    assert float(out["val/wta_error"]) == pytest.approx(_np_rates(pred, gt, nonocc, "bad")[1], rel=1e-6)
    assert float(out["val/bad1_all"]) == pytest.approx(_np_rates(pred, gt, mask, "bad", 1.0)[1], rel=1e-6)
    pipe = DisparityErrors("test", "pipeline")
    pipe.update(pred, gt, mask)  # no noc mask: noc metrics are NaN, never 0
    res = pipe.compute()
    assert "test/pipeline_error" in res and "test/pipeline_epe_all" in res
    assert math.isnan(float(res["test/pipeline_error"]))
    pipe.reset()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert math.isnan(float(pipe.compute()["test/pipeline_bad3_all"]))


@pytest.mark.parametrize("backend", ["torch", "auto"])
def test_wta_disparity_ignores_inf_and_nan(backend):
    vol = torch.full((1, 4, 1, 4), float("-inf"))
    vol[0, 0] = 0.1
    vol[0, 2, 0, 2] = 0.9
    vol[0, 3, 0, 1] = float("nan")
    vol[0, 1, 0, 1] = 0.5
    vol[0, 0, 0, 3] = float("nan")  # NaN is -inf: every cell -inf, so the first, d = 0 (once d = 1: -inf
    # became the lowest finite float, above the NaN made -inf)
    zoo_layout = vol.permute(0, 2, 3, 1).contiguous().permute(0, 3, 1, 2)  # where "auto" compiles
    for volume in (vol, zoo_layout):
        assert wta_disparity(volume, backend=backend).tolist() == [[[0.0, 1.0, 2.0, 0.0]]]


def test_wta_disparities_row_by_row_equal_a_pixel_loop_in_either_layout():
    from ssdm_lightning.evaluation.metrics import right_wta_disparity

    g = torch.Generator().manual_seed(5)
    volume = torch.rand(2, 6, 7, 15, generator=g)
    volume[0, 2, 3, 9] = float("nan")  # never the winner
    x = torch.arange(15).view(1, 1, 1, 15)
    volume = volume.masked_fill(x < torch.arange(6).view(1, 6, 1, 1), float("-inf"))
    b, n, h, w = volume.shape
    left = torch.zeros(b, h, w)
    right = torch.zeros(b, h, w)
    for i in range(b):
        for y in range(h):
            for xx in range(w):
                left[i, y, xx] = max(
                    (float(volume[i, d, y, xx]), d) for d in range(n) if xx >= d and not math.isnan(volume[i, d, y, xx])
                )[1]
                # right pixel xx matches left pixel xx + d
                right[i, y, xx] = max((float(volume[i, d, y, xx + d]), d) for d in range(n) if xx + d < w)[1]
    innermost = volume.permute(0, 2, 3, 1).contiguous().permute(0, 3, 1, 2)  # the zoo's layout
    for vol in (volume, innermost):
        for rows in (1, 3, 32):
            assert torch.equal(wta_disparity(vol, rows), left)
            assert torch.equal(right_wta_disparity(vol, rows), right)


def _band_bruteforce(gt: np.ndarray, valid: np.ndarray, radius: int, jump: float) -> np.ndarray:
    b, h, w = gt.shape
    edge = np.zeros_like(valid)
    for k in range(b):
        for y in range(h):
            for x in range(w):
                for dy, dx in ((0, 1), (1, 0)):
                    yy, xx = y + dy, x + dx
                    if (
                        yy < h
                        and xx < w
                        and valid[k, y, x]
                        and valid[k, yy, xx]
                        and abs(gt[k, y, x] - gt[k, yy, xx]) > jump
                    ):
                        edge[k, y, x] = edge[k, yy, xx] = True
    band = np.zeros_like(valid)
    for k, y, x in zip(*np.nonzero(edge)):
        band[k, max(0, y - radius) : y + radius + 1, max(0, x - radius) : x + radius + 1] = True
    return band


@pytest.mark.parametrize("radius", [0, 1, 3])
def test_discontinuity_band_matches_bruteforce(radius):
    g = torch.Generator().manual_seed(radius)
    gt = torch.randint(0, 4, (2, 9, 11), generator=g).float() * 1.5  # steps of 1.5 px: some jumps, some not
    valid = torch.rand(2, 9, 11, generator=g) > 0.2
    band = discontinuity_band(gt, valid, radius=radius, jump=2.0)
    assert band.dtype == torch.bool
    assert np.array_equal(band.numpy(), _band_bruteforce(gt.numpy(), valid.numpy(), radius, 2.0))


def test_discontinuity_band_of_a_step_and_of_a_plane():
    gt = torch.zeros(1, 5, 12)
    gt[..., 6:] = 10.0  # one vertical step between x=5 and x=6
    band = discontinuity_band(gt, torch.ones_like(gt, dtype=torch.bool), radius=2)
    assert band[0, 0].nonzero().flatten().tolist() == [3, 4, 5, 6, 7, 8]
    slope = torch.arange(12.0).expand(1, 5, 12) * 0.5  # a slanted plane: no discontinuity
    assert not discontinuity_band(slope, torch.ones_like(slope, dtype=torch.bool)).any()
    with pytest.raises(ValueError, match="radius"):
        discontinuity_band(gt, torch.ones_like(gt, dtype=torch.bool), radius=-1)


def _consistent_share_by_loops(volume: torch.Tensor, threshold: float = 1.1) -> list[float]:
    """Left and right WTA by explicit loops over pixels, then MC-CNN's check, columns x >= D only."""
    vol = volume.numpy()
    batch, ndisp, height, width = vol.shape
    shares = []
    for b in range(batch):
        kept = counted = 0
        for y in range(height):
            # -inf never wins; among equals the smallest disparity does (torch.argmax's first maximum)
            left = [int(np.argmax(vol[b, :, y, x])) for x in range(width)]
            right = [
                int(np.argmax([vol[b, d, y, u + d] if u + d < width else -np.inf for d in range(ndisp)]))
                for u in range(width)
            ]
            for x in range(ndisp - 1, width):
                counted += 1
                kept += abs(left[x] - right[x - left[x]]) < threshold
        shares.append(kept / counted)
    return shares


def test_lr_consistent_share_matches_pixel_loops():
    from ssdm_lightning.evaluation.metrics import lr_consistent_share

    g = torch.Generator().manual_seed(3)
    volume = torch.rand(2, 5, 6, 13, generator=g)
    volume[0, :, :, :6] *= 0.2  # a weaker left border: more ties with the right view's border
    x = torch.arange(13).view(1, 1, 1, 13)
    volume = volume.masked_fill(x < torch.arange(5).view(1, 5, 1, 1), float("-inf"))
    shares = lr_consistent_share(volume)
    assert shares.shape == (2,) and shares.dtype == torch.float32
    assert shares.tolist() == pytest.approx(_consistent_share_by_loops(volume))
    assert torch.equal(lr_consistent_share(volume, rows=4), shares)  # row chunks: the same share
    assert torch.equal(lr_consistent_share(volume, disparity=wta_disparity(volume)), shares)  # the caller's WTA
    # the zoo's volumes are disparity-innermost views: the same share from that layout, chunked or not
    innermost = volume.permute(0, 2, 3, 1).contiguous().permute(0, 3, 1, 2)
    assert torch.equal(lr_consistent_share(innermost), shares) and torch.equal(
        lr_consistent_share(innermost, rows=4), shares
    )
    assert 0.0 < float(shares.min()) and float(shares.max()) < 1.0  # random: neither all nor none


def test_lr_consistent_share_of_a_true_volume_is_one_and_needs_no_gt():
    """The volume of a fronto-parallel scene peaking at its disparity: every pixel consistent."""
    from ssdm_lightning.evaluation.metrics import LRConsistentShare, lr_consistent_share

    d_true, ndisp, width = 3, 8, 20
    volume = torch.zeros(1, ndisp, 4, width)
    volume[:, d_true] = 1.0
    volume = volume.masked_fill(
        torch.arange(width).view(1, 1, 1, width) < torch.arange(ndisp).view(1, ndisp, 1, 1), float("-inf")
    )
    assert lr_consistent_share(volume).tolist() == [1.0]
    # the set's number is the mean over images; two halves merge as DDP's sum reduction does
    whole, first, second = LRConsistentShare(), LRConsistentShare(), LRConsistentShare()
    values = torch.tensor([1.0, 0.5, 0.25])
    whole.update(values)
    first.update(values[:1])
    second.update(values[1:])
    first.share_sum += second.share_sum
    first.image_count += second.image_count
    assert float(whole.compute()) == pytest.approx(1.75 / 3) == float(first.compute())
    with warnings.catch_warnings():  # torchmetrics warns of a compute before any update: that is the case here
        warnings.simplefilter("ignore")
        assert math.isnan(float(LRConsistentShare().compute()))


def test_evaluate_pairs_measures_unlabelled_pairs_up_to_a_cap():
    """The fit's comparison: WTA error over the pairs with GT, the left-right consistent share over those and
    the first ``max_unlabelled`` without; the same numbers as the functions on each volume."""
    import zoo
    from datamodules import make_synthetic_pair
    from datamodules.lines import pair_to_sample
    from ssdm_lightning.evaluation.metrics import lr_consistent_share
    from ssdm_lightning.training.comparison import evaluate_pairs, evaluate_wta

    def batch(seed: int, labelled: bool) -> dict:
        sample = pair_to_sample(make_synthetic_pair(24, 48, 8, seed, name=f"pair{seed}"))
        if not labelled:
            sample = {k: v for k, v in sample.items() if k in ("name", "left", "right", "max_disparity")}
        return {k: ([v] if isinstance(v, str) else v[None]) for k, v in sample.items()}

    loader = [batch(0, True), batch(1, False), batch(2, False), batch(3, False)]
    metric = zoo.get_model("ad", preset="kitti")
    shares, errors = [], []
    for b in loader:
        volume = metric.cost_volume(b["left"], b["right"], int(b["max_disparity"]))
        shares.append(100 * float(lr_consistent_share(volume)[0]))
        if "disparity" in b:
            errors.append(100 * float(bad_pixel_rate(wta_disparity(volume), b["disparity"], b["nonocc"])[0]))
    every = evaluate_pairs(metric, loader)
    assert every["pairs"] == 4 and every["wta_lr_consistent"] == pytest.approx(np.mean(shares), abs=1e-4)
    assert every["wta_error"] == pytest.approx(errors[0], abs=1e-4) == evaluate_wta(metric, loader)
    capped = evaluate_pairs(metric, loader, max_unlabelled=1)
    assert capped["pairs"] == 2 and capped["wta_lr_consistent"] == pytest.approx(np.mean(shares[:2]), abs=1e-4)
    none = evaluate_pairs(metric, loader[1:], error_only=True)
    assert none["pairs"] == 0 and math.isnan(none["wta_error"]) and math.isnan(none["wta_lr_consistent"])
