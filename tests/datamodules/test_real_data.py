"""Slow: every real dataset under SSDM_DATA_ROOT loads, and its GT fits its images photometrically."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from datamodules import (
    Kitti2012DataModule,
    Kitti2015DataModule,
    MiddleburyDataModule,
    StereoFolderDataModule,
    photometric_error,
)

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def data_root() -> Path:
    root = os.environ.get("SSDM_DATA_ROOT")
    if not root or not Path(root).is_dir():
        pytest.skip("set SSDM_DATA_ROOT to the real data folder (e.g. /work/shared/data) to run this test")
    return Path(root)


def _sets(root: Path):
    return {
        "kitti2012": lambda: Kitti2012DataModule(str(root / "kitti2012"), use_test_images=True),
        "kitti2015": lambda: Kitti2015DataModule(str(root / "kitti2015"), use_test_images=True),
        "middlebury_v2": lambda: MiddleburyDataModule(str(root / "middlebury" / "v2")),
        "middeval3_trainingQ": lambda: MiddleburyDataModule(
            str(root / "middlebury" / "MiddEval3"), resolution="Q", max_disparity=64
        ),
        "eth3d": lambda: StereoFolderDataModule(
            str(root / "eth3d" / "two_view_training"), left="*/im0.png", right="*/im1.png", max_disparity=64
        ),
    }


EXPECTED = {  # (train pairs, pairs with GT)
    "kitti2012": (4, 2),
    "kitti2015": (4, 2),
    "middlebury_v2": (2, 2),
    "middeval3_trainingQ": (15, 0),
    "eth3d": (27, 0),
}


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_real_set_loads_and_gt_fits(data_root, name):
    module = _sets(data_root)[name]()
    module.setup("fit")
    train = module.pairs("train")
    labelled = [p for p in train if p.has_gt]
    assert (len(train), len(labelled)) == EXPECTED[name]
    for pair in train:
        loaded = pair.load()
        assert loaded.left.shape == loaded.right.shape == pair.shape
        assert 0 < loaded.max_disparity < pair.shape[1]
        assert np.isfinite(loaded.left).all() and 0 <= loaded.left.min() and loaded.left.max() <= 255
    for pair in labelled:
        at_gt, at_zero = photometric_error(pair), photometric_error(pair, 0.0)
        print(f"{pair.name}: mean |L(x) - R(x - d)| at GT {at_gt:.2f}, at d = 0 {at_zero:.2f}")
        assert at_gt < 0.5 * at_zero
        assert pair.load().disparity.max() <= pair.max_disparity + 1
    (item,) = module.train_dataset()[0]
    assert item["reference"].shape[1:3] == (1, module.strip_height + module.block_height - 1)


@pytest.mark.parametrize("scene", ["tsukuba", "venus"])
def test_derived_occlusions_agree_with_shipped_mask(data_root, scene):
    """The occlusions derived from the GT alone against Middlebury's own mask, away from the 20-pixel
    border its mask leaves unevaluated (which is no occlusion)."""
    from datamodules import occluded_from_disparity

    module = MiddleburyDataModule(str(data_root / "middlebury" / "v2"))
    module.setup("fit")
    pair = next(p for p in module.pairs("train") if p.name.endswith(scene)).load()
    inner = np.zeros_like(pair.valid)
    inner[20:-20, 20:-20] = True
    considered = pair.valid & inner
    shipped = considered & ~pair.nonocc
    derived = considered & occluded_from_disparity(pair.disparity, pair.valid)
    precision, recall = (derived & shipped).sum() / derived.sum(), (derived & shipped).sum() / shipped.sum()
    print(f"{scene}: precision {precision:.3f}, recall {recall:.3f}")
    assert precision > 0.9 and recall > 0.75
