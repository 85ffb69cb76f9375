"""Adaptive-support-weight aggregation against a pixel-by-pixel loop, and what it is for: depth edges."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from ssdm_lightning.pipeline import PipelineConfig, adaptive_support, run_pipeline

NEG = float("-inf")


def _loop(vol, ref, oth, radius, gamma_color, gamma_distance, sign):
    batch, ndisp, height, width = vol.shape
    out = vol.clone()
    for b, d, y, x in np.ndindex(batch, ndisp, height, width):
        if not math.isfinite(vol[b, d, y, x]):
            continue
        xm, num, den = x + sign * d, 0.0, 0.0
        for dy in range(-radius, radius + 1):
            for dx in range(-radius, radius + 1):
                qy, qx, qm = y + dy, x + dx, xm + dx
                if not (0 <= qy < height and 0 <= qx < width and 0 <= qm < width):
                    continue
                w = math.exp(-math.hypot(dy, dx) / gamma_distance)
                w *= math.exp(-abs(ref[b, 0, y, x] - ref[b, 0, qy, qx]) / gamma_color)
                w *= math.exp(-abs(oth[b, 0, y, xm] - oth[b, 0, qy, qm]) / gamma_color)
                num, den = num + w * vol[b, d, qy, qx], den + w
        out[b, d, y, x] = num / den
    return out


def _volume(sign, seed, batch=2, ndisp=4, height=5, width=7):
    gen = torch.Generator().manual_seed(seed)
    vol = torch.rand(batch, ndisp, height, width, generator=gen, dtype=torch.float64)
    x, d = torch.arange(width), torch.arange(ndisp)[:, None]
    outside = (x < d) if sign < 0 else (x + d >= width)  # the match leaves the other image
    vol = vol.masked_fill(outside[None, :, None, :], NEG)
    images = [torch.randn(batch, 1, height, width, generator=gen, dtype=torch.float64) for _ in range(2)]
    return vol, *images


@pytest.mark.parametrize("sign", [-1, 1])
@pytest.mark.parametrize("radius, gamma_color, gamma_distance", [(1, 0.5, 2.0), (2, 0.7, 3.0), (3, 5.0, 17.5)])
def test_adaptive_support_against_a_loop(sign, radius, gamma_color, gamma_distance):
    vol, ref, oth = _volume(sign, seed=radius)
    got = adaptive_support(vol, ref, oth, radius, gamma_color, gamma_distance, sign)
    want = _loop(vol, ref, oth, radius, gamma_color, gamma_distance, sign)
    assert got.dtype == torch.float64
    assert torch.equal(torch.isinf(got), torch.isinf(vol))  # cells without a match stay -inf
    torch.testing.assert_close(got, want, rtol=1e-12, atol=1e-12)


def test_constant_volume_and_radius_zero_are_unchanged():
    vol, ref, oth = _volume(-1, seed=4)
    torch.testing.assert_close(adaptive_support(vol, ref, oth, 0), vol)
    flat = torch.where(torch.isinf(vol), vol, torch.full_like(vol, 0.3))
    torch.testing.assert_close(adaptive_support(flat, ref, oth, 2, 0.5, 3.0), flat)
    assert adaptive_support(vol.float(), ref.float(), oth.float(), 1).dtype == torch.float32


def _two_layers(height=32, width=64, background=2, foreground=7, x0=28, x1=48, seed=0):
    """A dark textured background and a bright textured rectangle in front of it (rows 8..23, columns
    x0..x1 - 1 of the left image): left, right images and the left view's GT."""
    rng = np.random.default_rng(seed)
    back = rng.uniform(0, 100, size=(height, width + foreground))
    front = rng.uniform(150, 250, size=(height, width + foreground))
    gt = np.full((height, width), background)
    gt[8:24, x0:x1] = foreground
    # R(x - d) = L(x): the right image is the background texture, the left one the same shifted by d
    right = back[:, foreground : foreground + width].copy()
    left = back[:, foreground - background : foreground - background + width].copy()
    left[8:24, x0:x1] = front[8:24, x0:x1]
    right[8:24, x0 - foreground : x1 - foreground] = front[8:24, x0:x1]
    return left, right, gt


def test_adaptive_support_fattens_the_foreground_less_than_a_box():
    left, right, gt = _two_layers()
    ndisp = 10
    lt = torch.from_numpy(left)[None, None].float()
    rt = torch.from_numpy(right)[None, None].float()
    # a pixel-wise similarity, -|L(x) - R(x - d)|
    sim = torch.full((1, ndisp, *left.shape), NEG)
    for d in range(ndisp):
        sim[0, d, :, d:] = -(lt[0, 0, :, d:] - rt[0, 0, :, : left.shape[1] - d]).abs() / 255.0
    scale = float(torch.cat([lt, rt]).std())
    lt, rt = (lt - lt.mean()) / scale, (rt - rt.mean()) / scale
    box = adaptive_support(sim, lt, rt, 4, 1e6, 1e6)  # weights all 1: a 9x9 box
    asw = adaptive_support(sim, lt, rt, 4, 0.2, 17.5)
    near = np.zeros_like(gt, dtype=bool)
    near[4:28, 20:56] = True  # the rectangle's edges, 4 px either way
    near[12:20, 36:40] = False
    near[8:24, 23:28] = False  # background seen by the left camera only (occluded): no right answer

    def errors(volume):
        return int(((np.abs(volume.argmax(dim=1)[0].numpy() - gt) > 0) & near)[:, ndisp:].sum())

    assert errors(box) > 100  # the box fattens the rectangle (about 140 pixels for seeds 0-3)
    assert errors(asw) < 5  # (none for seeds 0-3)


def test_pipeline_asw_step():
    vol, ref, oth = _volume(-1, seed=5, batch=1, ndisp=4, height=8, width=12)
    vol, ref, oth = vol.float(), ref.float(), oth.float()
    config = PipelineConfig(similarity="negate", asw=True, asw_radius=2, stop_after="asw")
    want = adaptive_support(vol, ref, oth, 2).nan_to_num(nan=0.0, neginf=-1e30).argmax(dim=1).float()
    assert torch.equal(run_pipeline(vol, None, ref, oth, config), want)
    # with the step off, stopping there is the raw volume's WTA
    raw = PipelineConfig(similarity="negate", stop_after="asw")
    assert torch.equal(
        run_pipeline(vol, None, ref, oth, raw),
        run_pipeline(vol, None, ref, oth, PipelineConfig(similarity="negate", stop_after="cost")),
    )


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"radius": -1}, "radius"),
        ({"radius": 1.5}, "radius"),
        ({"gamma_color": 0.0}, "gamma"),
        ({"gamma_distance": -1.0}, "gamma"),
        ({"sign": 0}, "sign"),
    ],
)
def test_bad_arguments(kwargs, match):
    vol, ref, oth = _volume(-1, seed=6)
    with pytest.raises(ValueError, match=match):
        adaptive_support(vol, ref, oth, **kwargs)


@pytest.mark.parametrize("field, value", [("asw_radius", 0), ("asw_gamma_color", 0.0), ("asw_gamma_distance", -2.0)])
def test_config_refuses_bad_asw_settings(field, value):
    with pytest.raises(ValueError, match=field):
        PipelineConfig(**{field: value})


def test_pipeline_asw_with_a_right_volume_recovers_a_constant_disparity():
    from ssdm_lightning.pipeline import right_volume_from_left

    gen = torch.Generator().manual_seed(7)
    left = torch.randn(1, 1, 12, 24, generator=gen)
    right = torch.roll(left, -3, dims=3)  # R(x - 3) = L(x)
    sim = torch.full((1, 6, 12, 24), NEG)
    for d in range(6):
        sim[0, d, :, d:] = -(left[0, 0, :, d:] - right[0, 0, :, : 24 - d]).abs()
    config = PipelineConfig.preset("middlebury", asw=True, similarity="negate", lr_check=True, pi1=0.05, pi2=0.2)
    assert config.asw
    disp = run_pipeline(sim, right_volume_from_left(sim), left, right, config)
    assert (disp[:, :, 8:] - 3).abs().max() < 0.5
