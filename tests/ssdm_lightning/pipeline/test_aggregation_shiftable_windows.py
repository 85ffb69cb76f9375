"""Shiftable windows against a pixel-by-pixel loop, as a pipeline step, and what they are for: depth edges."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ssdm_lightning.pipeline import PipelineConfig, run_pipeline, shiftable_windows

NEG = float("-inf")


def _loop(vol, radius):
    batch, ndisp, height, width = vol.shape
    out = vol.clone()
    for b, d, y, x in np.ndindex(batch, ndisp, height, width):
        if vol[b, d, y, x] == NEG:
            continue
        best = NEG
        for qy in range(max(0, y - radius), min(height, y + radius + 1)):
            for qx in range(max(0, x - radius), min(width, x + radius + 1)):
                best = max(best, float(vol[b, d, qy, qx]))
        out[b, d, y, x] = best
    return out


def _left_volume(seed, batch=2, ndisp=4, height=5, width=7, dtype=torch.float64):
    vol = torch.rand(batch, ndisp, height, width, generator=torch.Generator().manual_seed(seed), dtype=dtype)
    for d in range(ndisp):
        vol[:, d, :, :d] = NEG  # x < d: no match in the right image
    return vol


@pytest.mark.parametrize("radius", [0, 1, 2, 4])
def test_matches_loop_and_keeps_no_match_cells(radius):
    vol = _left_volume(radius)
    out = shiftable_windows(vol, radius)
    assert out.dtype == vol.dtype and torch.equal(out, _loop(vol, radius))
    assert torch.equal(torch.isneginf(out), torch.isneginf(vol))
    # the right view's volume has its -inf cells on the other side: the same rule, no geometry assumed
    right = vol.flip(-1)
    assert torch.equal(shiftable_windows(right, radius), _loop(right, radius))


def test_layout_and_input_untouched():
    vol = _left_volume(7, dtype=torch.float32)
    band = vol.permute(0, 2, 3, 1).contiguous().permute(0, 3, 1, 2)  # a metric's volume: a permuted band
    before = band.clone()
    assert torch.equal(shiftable_windows(band, 2), shiftable_windows(vol, 2))
    assert torch.equal(band, before)


@pytest.mark.parametrize("radius", [-1, 1.5, True])
def test_bad_radius(radius):
    with pytest.raises(ValueError, match="radius must be an int >= 0"):
        shiftable_windows(_left_volume(0), radius)
    with pytest.raises(ValueError, match="shift_radius must be an int >= 0"):
        PipelineConfig(shift_radius=radius)


def test_pipeline_shift_step():
    vol = _left_volume(3, batch=1, dtype=torch.float32)
    img = torch.randn(1, 1, 5, 7)
    config = PipelineConfig(similarity="negate", shift_radius=1, stop_after="shift")
    want = shiftable_windows(vol, 1).nan_to_num(neginf=-1e30).argmax(dim=1).float()
    assert torch.equal(run_pipeline(vol, None, img, img, config), want)
    # off, stopping there is the raw volume's WTA
    raw = PipelineConfig(similarity="negate", stop_after="shift")
    assert torch.equal(
        run_pipeline(vol, None, img, img, raw),
        run_pipeline(vol, None, img, img, PipelineConfig(similarity="negate", stop_after="cost")),
    )
    with pytest.warns(FutureWarning, match="removed in ssdm 0.2.0"):
        assert PipelineConfig.preset("middlebury_shift_asw").shift_radius == 5


def test_the_presets_chosen_on_three_pairs_warn_and_the_others_do_not():
    import warnings

    for name, reason in (("middlebury_asw", "venus 1.13 -> 0.55"), ("middlebury_shift_asw", "from 6.15% to 7.08%")):
        with pytest.warns(FutureWarning, match=f"pipeline preset '{name}' is deprecated.*{reason}.*asw: true"):
            config = PipelineConfig.preset(name)
        assert config.asw  # still what it was
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for name in ("kitti2012", "kitti2015", "kitti2015_ext", "middlebury"):
            PipelineConfig.preset(name)
        PipelineConfig.preset("middlebury", asw=True, shift_radius=5)  # the steps themselves stay settings


def test_a_fixed_window_fattens_the_foreground_a_shifted_one_does_not():
    # a box-filtered AD volume of a textured scene: a foreground square (disparity 4) before a background
    # (disparity 1); the fixed 5x5 window drags the square's disparity onto the background next to it
    gen = torch.Generator().manual_seed(0)
    height, width, ndisp, half = 24, 40, 6, 2
    # a faint background beside a strongly textured square: the square's part of a window decides its match
    background = 0.5 + 0.05 * torch.rand(height, width + 1, generator=gen)
    square = torch.rand(height, width, generator=gen)
    gt = torch.ones(height, width, dtype=torch.long)
    gt[8:16, 20:28] = 4
    left = torch.where(gt == 4, square, background[:, :width])  # left(x) = right(x - d)
    right = background[:, 1:].clone()
    right[8:16, 16:24] = square[8:16, 20:28]
    vol = torch.full((1, ndisp, height, width), NEG)
    box = torch.nn.AvgPool2d(2 * half + 1, 1, half, count_include_pad=False)
    for d in range(ndisp):
        diff = torch.zeros(height, width)
        diff[:, d:] = (left[:, d:] - right[:, : width - d]).abs()
        vol[0, d, :, d:] = -box(diff[None, None])[0, 0, :, d:]
    near = torch.zeros(height, width, dtype=torch.bool)
    near[8 - half : 16 + half, 20 - half : 28 + half] = True
    near &= gt == 1  # background pixels within 2 px of the square
    near[8:16, 17:20] = False  # background the square hides from the right camera: no right answer

    def errors(volume):
        return int(((volume.argmax(dim=1)[0] != gt) & near).sum())

    assert errors(vol) > 40  # of 64 (58 with seed 0)
    assert errors(shiftable_windows(vol, half)) <= 4  # (none with seed 0)
