"""Pipeline steps against brute-force references on tiny inputs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from ssdm_lightning.pipeline import (
    CORRECT,
    MISMATCH,
    OCCLUSION,
    PRESETS,
    STEPS,
    PipelineConfig,
    bilateral_filter,
    cbca,
    cost_from_similarity,
    cross,
    fill_mismatches,
    fill_occlusions,
    load_pipeline_config,
    lr_check,
    median_filter,
    right_volume_from_left,
    run_pipeline,
    sgm,
    subpixel,
)
from ssdm_lightning.pipeline.sgm import DIRECTIONS

ROOT = Path(__file__).resolve().parents[3]


def _sgm_reference(cost, ref, oth, pi1, pi2, q1, q2, alpha1, tau_so, sign, direction):
    """MC-CNN's sgm2 kernel, pixel by pixel, one direction."""
    nd, h, w = cost.shape
    dx, dy = direction
    L = np.zeros_like(cost)
    xs = range(w) if dx >= 0 else range(w - 1, -1, -1)
    ys = range(h) if dy >= 0 else range(h - 1, -1, -1)
    for y in ys:
        for x in xs:
            py, px = y - dy, x - dx
            if not (0 <= py < h and 0 <= px < w):
                L[:, y, x] = cost[:, y, x]
                continue
            prev = L[:, py, px]
            low = prev.min()
            for d in range(nd):
                d1 = abs(ref[y, x] - ref[py, px])
                xx = x + sign * d
                d2 = 10.0 if not (0 <= xx < w and 0 <= xx - dx < w) else abs(oth[y, xx] - oth[py, xx - dx])
                if d1 < tau_so and d2 < tau_so:
                    p1, p2 = pi1, pi2
                elif d1 > tau_so and d2 > tau_so:
                    p1, p2 = pi1 / (q1 * q2), pi2 / (q1 * q2)
                else:
                    p1, p2 = pi1 / q1, pi2 / q1
                best = min(prev[d], low + p2)
                if d - 1 >= 0:
                    best = min(best, prev[d - 1] + (p1 / alpha1 if direction == (0, 1) else p1))
                if d + 1 < nd:
                    best = min(best, prev[d + 1] + (p1 / alpha1 if direction == (0, -1) else p1))
                L[d, y, x] = cost[d, y, x] + best - low
    return L


@pytest.mark.parametrize("direction", DIRECTIONS)
@pytest.mark.parametrize("sign", [-1, 1])
def test_sgm_single_direction_matches_bruteforce(direction, sign):
    g = torch.Generator().manual_seed(0)
    cost = torch.rand(1, 5, 4, 7, generator=g, dtype=torch.float64)
    ref = torch.rand(1, 1, 4, 7, generator=g, dtype=torch.float64) * 0.3
    oth = torch.rand(1, 1, 4, 7, generator=g, dtype=torch.float64) * 0.3
    args = dict(pi1=0.3, pi2=1.1, q1=3.0, q2=2.0, alpha1=1.5, tau_so=0.1)
    ours = sgm(cost, ref, oth, sign=sign, directions=[direction], **args)[0].numpy()
    expected = _sgm_reference(
        cost[0].numpy(), ref[0, 0].numpy(), oth[0, 0].numpy(), sign=sign, direction=direction, **args
    )
    np.testing.assert_allclose(ours, expected, rtol=1e-10, atol=1e-10)


def test_sgm_four_directions_is_mean():
    g = torch.Generator().manual_seed(1)
    cost = torch.rand(2, 4, 5, 6, generator=g)
    img = torch.rand(2, 1, 5, 6, generator=g)
    each = [sgm(cost, img, img, 0.5, 2.0, directions=[r]) for r in DIRECTIONS]
    torch.testing.assert_close(sgm(cost, img, img, 0.5, 2.0), sum(each) / 4)


def _cross_reference(img, l1, tau1):
    h, w = img.shape
    out = np.zeros((4, h, w), dtype=np.int64)
    for y in range(h):
        for x in range(w):
            for k, (dx, dy) in enumerate(((-1, 0), (1, 0), (0, -1), (0, 1))):
                xx, yy = x + dx, y + dy
                while True:
                    if not (0 <= xx < w and 0 <= yy < h):
                        break
                    dist = max(abs(xx - x), abs(yy - y))
                    if dist != 1:
                        if abs(img[y, x] - img[yy, xx]) >= tau1 or dist >= l1:
                            break
                    xx, yy = xx + dx, yy + dy
                out[k, y, x] = xx if k <= 1 else yy
    return out


def _cbca_reference(vol, c0, c1, sign):
    nd, h, w = vol.shape
    out = vol.copy()
    for d in range(nd):
        for y in range(h):
            for x in range(w):
                xo = x + sign * d
                if not 0 <= xo < w:
                    continue
                total, cnt = 0.0, 0
                for yy in range(max(c0[2, y, x], c1[2, y, xo]) + 1, min(c0[3, y, x], c1[3, y, xo])):
                    lo = max(c0[0, yy, x], c1[0, yy, xo] - sign * d)
                    hi = min(c0[1, yy, x], c1[1, yy, xo] - sign * d)
                    for xx in range(lo + 1, hi):
                        total += vol[d, yy, xx]
                        cnt += 1
                out[d, y, x] = total / cnt
    return out


@pytest.mark.parametrize("sign", [-1, 1])
def test_cross_and_cbca_match_bruteforce(sign):
    g = torch.Generator().manual_seed(2)
    left = (torch.rand(1, 1, 6, 8, generator=g) * 4).round() / 4
    right = (torch.rand(1, 1, 6, 8, generator=g) * 4).round() / 4
    c0, c1 = cross(left, 4, 0.3), cross(right, 4, 0.3)
    np.testing.assert_array_equal(c0[0].numpy(), _cross_reference(left[0, 0].numpy(), 4, 0.3))
    vol = torch.rand(1, 3, 6, 8, generator=g, dtype=torch.float64)
    ours = cbca(vol, c0, c1, sign, chunk=2)[0].numpy()
    np.testing.assert_allclose(ours, _cbca_reference(vol[0].numpy(), c0[0].numpy(), c1[0].numpy(), sign), rtol=1e-10)


def test_right_volume_from_left():
    left = torch.randn(1, 3, 2, 6)
    right = right_volume_from_left(left)
    for d in range(3):
        for x in range(6):
            if x + d < 6:
                assert right[0, d, :, x].tolist() == left[0, d, :, x + d].tolist()
            else:
                assert torch.isinf(right[0, d, :, x]).all()


def test_cost_from_similarity_units_and_invalid():
    sim = torch.tensor([0.0, 0.5, 1.0, float("-inf")]).view(1, 4, 1, 1)
    cost = cost_from_similarity(sim, "cosine01")
    assert cost.flatten().tolist() == [1.0, 0.0, -1.0, 1.0]  # -cos; the impossible cell takes the worst cost
    assert cost_from_similarity(sim, "negate").flatten().tolist() == [-0.0, -0.5, -1.0, -0.0]
    with pytest.raises(ValueError, match="cosine01"):
        cost_from_similarity(sim, "bogus")


def _lr_reference(d0, d1, ndisp, threshold=1.1):
    """MC-CNN's outlier_detection, pixel by pixel."""
    h, w = d0.shape
    out = np.zeros((h, w), dtype=np.uint8)
    for y in range(h):
        for x in range(w):
            d = int(d0[y, x])
            if x - d < 0:
                out[y, x] = OCCLUSION
            elif abs(d0[y, x] - d1[y, x - d]) < threshold:
                out[y, x] = CORRECT
            else:
                out[y, x] = OCCLUSION
                for dd in range(ndisp):
                    if x - dd >= 0 and abs(dd - d1[y, x - dd]) < threshold:
                        out[y, x] = MISMATCH
                        break
    return out


def test_lr_check_matches_bruteforce():
    g = torch.Generator().manual_seed(6)
    d0 = torch.randint(0, 7, (2, 5, 13), generator=g).float()
    d1 = torch.randint(0, 7, (2, 5, 13), generator=g).float()
    labels = lr_check(d0, d1, 7)
    for b in range(2):
        np.testing.assert_array_equal(labels[b].numpy(), _lr_reference(d0[b].numpy(), d1[b].numpy(), 7))


def test_lr_check_occluded_strip_and_mismatch():
    """A row of 16 px: background d=2, a foreground block d=6 at left x 8..11 (right x 2..5)."""
    width = 16
    d_left = torch.full((1, 1, width), 2.0)
    d_left[0, 0, 8:12] = 6.0
    d_right = torch.full((1, 1, width), 2.0)
    d_right[0, 0, 2:6] = 6.0
    d_left[0, 0, 10] = 0.0  # a wrong match inside the foreground: right x 10 (d1 = 2) disagrees
    labels = lr_check(d_left, d_right, num_disparities=7)[0, 0].tolist()
    # left x 4..7 see right x 2..5, covered by the foreground: inconsistent. No right pixel maps back to
    # x 5, 6 (occluded); x 4 and 7 are within MC-CNN's +-1 slack of a right pixel's match (mismatch).
    assert labels[5] == OCCLUSION and labels[6] == OCCLUSION
    assert labels[4] == MISMATCH and labels[7] == MISMATCH
    assert labels[10] == MISMATCH  # right pixel 4 (d1 = 6) maps back to it
    assert labels[0] == OCCLUSION and labels[1] == OCCLUSION  # x - d < 0
    assert all(labels[x] == CORRECT for x in (2, 3, 8, 9, 11, 12, 15))
    filled = fill_occlusions(d_left, lr_check(d_left, d_right, 7))
    assert filled[0, 0, 5].item() == 2.0 and filled[0, 0, 6].item() == 2.0  # from x=3 on the left
    assert filled[0, 0, 0].item() == 2.0  # nothing correct on its left: the nearest on its right
    both = fill_mismatches(filled, lr_check(d_left, d_right, 7))
    assert both[0, 0, 10].item() in (2.0, 6.0) and both[0, 0, 11].item() == 6.0


def test_fill_mismatches_median_of_rays():
    disp = torch.arange(25, dtype=torch.float32).view(1, 5, 5)
    labels = torch.zeros(1, 5, 5, dtype=torch.uint8)
    labels[0, 2, 2] = MISMATCH
    out = fill_mismatches(disp, labels)
    # 16 rays from (2, 2), each stopping on the first pixel (rounded half away from zero)
    from ssdm_lightning.pipeline.refine import MISMATCH_DIRECTIONS

    vals = []
    for dx, dy in MISMATCH_DIRECTIONS:
        xx, yy = 2 + dx, 2 + dy
        xi, yi = int(np.sign(xx) * np.floor(abs(xx) + 0.5)), int(np.sign(yy) * np.floor(abs(yy) + 0.5))
        vals.append(float(disp[0, yi, xi]))
    assert out[0, 2, 2].item() == sorted(vals)[len(vals) // 2]
    assert torch.equal(out[labels != MISMATCH], disp[labels != MISMATCH])


def test_subpixel_parabola():
    d = torch.arange(6, dtype=torch.float64)
    cost = ((d - 2.3) ** 2).view(1, 6, 1, 1).expand(1, 6, 1, 3).clone()
    cost[0, :, 0, 1] = torch.tensor([5.0, 0.0, 5.0, 5.0, 5.0, 5.0])  # d=1 exact minimum: no shift
    cost[0, :, 0, 2] = (d - 5.0) ** 2  # d = D: no parabola
    disp = torch.tensor([[[2.0, 1.0, 5.0]]])
    out = subpixel(disp, cost)
    assert out[0, 0, 0].item() == pytest.approx(2.3)
    assert out[0, 0, 1].item() == 1.0 and out[0, 0, 2].item() == 5.0
    flat = torch.zeros(1, 6, 1, 1, dtype=torch.float64)
    flat[0, 1] = -1.0
    flat[0, 0] = 10.0
    assert subpixel(torch.tensor([[[1.0]]]), flat).item() == pytest.approx(
        1.0 + 10.0 / 24.0
    )  # c- = 10, c0 = -1, c+ = 0
    steep = torch.tensor([0.0, 0.0, 1e-4, 100.0, 0.0, 0.0], dtype=torch.float64).view(1, 6, 1, 1)
    assert subpixel(torch.tensor([[[2.0]]]), steep).item() >= 1.0  # clipped to +-1


def test_median_filter_bruteforce():
    g = torch.Generator().manual_seed(3)
    disp = torch.rand(1, 6, 7, generator=g)
    out = median_filter(disp, 5)
    a = disp[0].numpy()
    for y in range(6):
        for x in range(7):
            win = np.sort(a[max(0, y - 2) : y + 3, max(0, x - 2) : x + 3].ravel())
            assert out[0, y, x].item() == pytest.approx(win[len(win) // 2])


def test_bilateral_bruteforce():
    g = torch.Generator().manual_seed(4)
    disp = (torch.rand(1, 6, 7, generator=g) * 6).round()
    sigma, t = 1.0, 2.0
    out = bilateral_filter(disp, sigma, t)
    a, r = disp[0].numpy(), 3
    for y in range(6):
        for x in range(7):
            num = den = 0.0
            for yy in range(y - r, y + r + 1):
                for xx in range(x - r, x + r + 1):
                    if 0 <= yy < 6 and 0 <= xx < 7 and abs(a[yy, xx] - a[y, x]) < t:
                        w = np.exp(-((yy - y) ** 2 + (xx - x) ** 2) / (2 * sigma**2))
                        num, den = num + w * a[yy, xx], den + w
            assert out[0, y, x].item() == pytest.approx(num / den, rel=1e-5)


def _synthetic(disp_true=3, h=12, w=24, seed=5):
    g = torch.Generator().manual_seed(seed)
    right = torch.rand(1, 1, h, w, generator=g)
    left = torch.roll(right, disp_true, dims=3)  # left(x) = right(x - d)
    nd = 6
    sim = torch.full((1, nd, h, w), float("-inf"))
    for d in range(nd):
        sim[0, d, :, d:] = 1 - (left[0, 0, :, d:] - right[0, 0, :, : w - d]).abs()
    return sim, left, right


@pytest.mark.parametrize("stop_after", STEPS)
def test_run_pipeline_recovers_constant_disparity(stop_after):
    sim, left, right = _synthetic()
    cfg = PipelineConfig.preset("kitti2015", similarity="negate", pi1=0.05, pi2=0.2, stop_after=stop_after)
    disp = run_pipeline(sim, None, left, right, cfg)
    assert disp.shape == (1, 12, 24) and disp.dtype == torch.float32
    assert (disp[:, :, 8:] - 3).abs().max() < 0.5


def test_run_pipeline_with_aggregation_and_right_volume():
    sim, left, right = _synthetic()
    cfg = PipelineConfig.preset("middlebury", similarity="negate", aggregation=True, cbca_l1=4,
                                cbca_tau1=0.5, cbca_i1=1, cbca_i2=1, lr_check=True, pi1=0.05, pi2=0.2)  # fmt: skip
    disp = run_pipeline(sim, right_volume_from_left(sim), left, right, cfg)
    assert (disp[:, :, 8:] - 3).abs().max() < 0.5


def test_config_errors_and_presets():
    with pytest.raises(ValueError, match="bilateral"):
        PipelineConfig(stop_after="nope")
    with pytest.raises(ValueError, match="pi1"):
        PipelineConfig.from_dict({"pi_1": 3})
    with pytest.raises(ValueError, match="kitti2015"):
        PipelineConfig.preset("kitty")
    assert PipelineConfig.preset("kitti2015_ext").pi2 == 18.38


@pytest.mark.filterwarnings("ignore:pipeline preset:FutureWarning")  # the two deprecated presets still match
@pytest.mark.parametrize("name", sorted(PRESETS))
def test_yaml_presets_parse_and_match(name):
    path = ROOT / "configs" / "pipeline" / f"{name}.yaml"
    assert load_pipeline_config(path) == PipelineConfig.preset(name)
    assert load_pipeline_config(path).aggregation is False


def test_sgm_per_item_signs_and_layouts_match_separate_calls():
    """One batched call over both views (sign per item) equals one call per view, whatever the layout."""
    g = torch.Generator().manual_seed(3)
    cost = torch.rand(2, 6, 5, 9, generator=g)
    ref = torch.rand(2, 1, 5, 9, generator=g) * 0.3
    oth = torch.rand(2, 1, 5, 9, generator=g) * 0.3
    args = (0.3, 1.1, 3.0, 2.0, 1.5, 0.1)
    both = sgm(cost, ref, oth, *args, sign=[-1, 1])
    for b, s in enumerate((-1, 1)):
        one = sgm(cost[b : b + 1], ref[b : b + 1], oth[b : b + 1], *args, sign=s)
        assert torch.equal(both[b : b + 1], one)
    # disparity-innermost input (the zoo's layout) gives the same floats as a contiguous one
    inner = cost.permute(0, 2, 3, 1).contiguous().permute(0, 3, 1, 2)
    assert torch.equal(sgm(inner, ref, oth, *args, sign=[-1, 1]), both)
    with pytest.raises(ValueError, match="one per batch item"):
        sgm(cost, ref, oth, *args, sign=[-1])


@pytest.mark.parametrize("ndisp", [1, 4, 9])
@pytest.mark.parametrize("inner", [False, True])
def test_right_volume_from_left_layouts_and_wide_ranges(ndisp, inner):
    g = torch.Generator().manual_seed(4)
    left = torch.rand(2, ndisp, 3, 9, generator=g)
    if inner:
        left = left.permute(0, 2, 3, 1).contiguous().permute(0, 3, 1, 2)
    out = right_volume_from_left(left, fill=-7.0)
    expected = torch.full_like(left, -7.0)
    for d in range(ndisp):
        expected[:, d, :, : 9 - d] = left[:, d, :, d:]
    assert torch.equal(out, expected)
    cost = cost_from_similarity(left)
    assert torch.equal(cost, 1.0 - 2.0 * left.contiguous())


def test_shipped_weights_carry_their_own_pipeline_settings(monkeypatch, tmp_path):
    # settings chosen for shipped weights on the validation pool replace the preset's for those weights only
    import dataclasses

    import zoo
    from ssdm_lightning.pipeline import PipelineConfig, load_pipeline_config
    from ssdm_lightning.training.module import SSDMModule

    shipped = dataclasses.replace(zoo.PRETRAINED["mccnn_fst_mb"], pipeline={"middlebury": {"pi1": 1.15, "sgm": False}})
    monkeypatch.setitem(zoo.PRETRAINED, "mccnn_fst_mb", shipped)
    own = load_pipeline_config("middlebury", weights="mccnn_fst_mb")
    assert (own.pi1, own.sgm, own.pi2) == (1.15, False, PipelineConfig.preset("middlebury").pi2)
    assert zoo.pipeline_settings("mccnn_fst_mb", "kitti2015") == {}  # another preset keeps MC-CNN's
    assert load_pipeline_config("middlebury", weights="mccnn_fst_kitti") == PipelineConfig.preset("middlebury")
    assert load_pipeline_config("middlebury", weights=str(tmp_path / "run.ckpt")) == PipelineConfig.preset("middlebury")
    # an explicit setting still wins, and a YAML file is the user's own: taken as written
    assert load_pipeline_config("middlebury", weights="mccnn_fst_mb", sgm=True).sgm is True
    yaml_file = tmp_path / "mine.yaml"
    yaml_file.write_text("sgm: true\npi1: 3.0\n")
    assert load_pipeline_config(yaml_file, weights="mccnn_fst_mb").pi1 == 3.0
    module = SSDMModule(net="mccnn_fst_skip", preset="middlebury", pretrained="mccnn_fst_mb", pipeline="middlebury")
    assert module.pipeline_config.pi1 == 1.15 and module.pipeline_config.sgm is False
    with pytest.raises(ValueError, match="unknown pretrained metric 'nope'; valid: .*mccnn_fst_mb"):
        zoo.pipeline_settings("nope", "middlebury")
