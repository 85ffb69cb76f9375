"""occluded_from_disparity: brute force on tiny inputs, a hand-made step, and the loaders that use it."""

from __future__ import annotations

import numpy as np
import pytest

from datamodules import load_motorcycle, occluded_from_disparity, write_pfm
from datamodules.middlebury import load_pfm_gt, load_png_gt


def occluded_brute_force(disparity: np.ndarray, valid: np.ndarray) -> np.ndarray:
    height, width = disparity.shape
    out = np.zeros((height, width), dtype=bool)
    for y in range(height):
        for x in range(width):
            if not valid[y, x]:
                continue
            match = x - disparity[y, x]
            hidden = any(valid[y, k] and k - disparity[y, k] < match for k in range(x + 1, width))
            out[y, x] = match < 0 or hidden
    return out


@pytest.mark.parametrize("seed", range(5))
def test_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    disparity = rng.integers(0, 6, size=(4, 13)).astype(np.float32) + rng.choice([0.0, 0.5], size=(4, 13))
    valid = rng.random((4, 13)) > 0.2
    np.testing.assert_array_equal(occluded_from_disparity(disparity, valid), occluded_brute_force(disparity, valid))


def test_step_occludes_the_band_left_of_the_foreground():
    # background at d = 2, a foreground block at d = 5 on columns 6..9: the background pixels whose match
    # falls under the block (4, 5; 3 ties with the block's edge) and those matching left of the right
    # image (0, 1) are occluded
    disparity = np.full((2, 16), 2.0, dtype=np.float32)
    disparity[:, 6:10] = 5.0
    occluded = occluded_from_disparity(disparity, np.ones_like(disparity, dtype=bool))
    assert np.flatnonzero(occluded[0]).tolist() == [0, 1, 4, 5]
    assert (occluded[0] == occluded[1]).all()


def test_invalid_pixels_neither_occlude_nor_are_marked():
    disparity = np.full((1, 16), 2.0, dtype=np.float32)
    disparity[:, 6:10] = 5.0
    valid = np.ones_like(disparity, dtype=bool)
    valid[:, 6:10] = False  # no GT on the foreground: nothing is known to hide the background
    occluded = occluded_from_disparity(disparity, valid)
    assert np.flatnonzero(occluded[0]).tolist() == [0, 1]


def test_rejects_mismatched_shapes():
    with pytest.raises(ValueError, match="one \\(H, W\\) shape"):
        occluded_from_disparity(np.zeros((3, 4)), np.ones((3, 5), dtype=bool))


def test_middlebury_gt_without_mask_drops_derived_occlusions(tmp_path):
    disparity = np.full((3, 20), 2.0, dtype=np.float32)
    disparity[:, 8:12] = 6.0
    write_pfm(tmp_path / "disp0.pfm", disparity)
    _, valid, nonocc = load_pfm_gt(str(tmp_path / "disp0.pfm"), None)
    assert valid.all()
    assert np.flatnonzero(~nonocc[0]).tolist() == [0, 1, 5, 6, 7]
    import cv2

    cv2.imwrite(str(tmp_path / "disp1.png"), np.round(disparity * 3).astype(np.uint8))
    _, _, png_nonocc = load_png_gt(str(tmp_path / "disp1.png"), 3.0, None)
    np.testing.assert_array_equal(png_nonocc, nonocc)


def test_motorcycle_nonocc_excludes_its_occlusions():
    pair = load_motorcycle()
    occluded = pair.valid & ~pair.nonocc
    assert 0.09 < occluded[pair.valid].mean() < 0.12  # about one valid pixel in ten
    np.testing.assert_array_equal(occluded, occluded_from_disparity(pair.disparity, pair.valid))
