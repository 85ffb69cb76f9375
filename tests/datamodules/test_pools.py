"""The labelled validation pools: their pairs, the GT check that leaves a misfit out, and their use in a mixture."""

from __future__ import annotations

import logging
import shutil

import cv2
import numpy as np
import pytest

from datamodules import (
    DataError,
    MixtureDataModule,
    PoolDataModule,
    StereoFolderDataModule,
    get_datamodule,
    gt_fits,
    list_pools,
)


def _indoor_root(fresh_root, fake_module):
    """The indoor pool's layout over fake scenes: v2/tsukuba, two 2006 third-size scenes, a 2005 half-size one."""
    middlebury = fresh_root / "middlebury"
    rng = np.random.default_rng(5)
    for folder, name, scale, d in (
        ("2006/thirdsize", "Baby1", 3, 4),
        ("2006/thirdsize", "Monopoly", 3, 6),
        ("2005/halfsize", "Dolls", 2, 5),
    ):
        left, right, gt = fake_module.stereo_views(rng, d, 24, 64, colour=True)
        scene = middlebury / folder / name
        fake_module._imwrite(scene / "view1.png", left)
        fake_module._imwrite(scene / "view5.png", right)
        fake_module._imwrite(scene / "disp1.png", np.round(gt * scale).astype(np.uint8))
    return fresh_root


def test_driving_pool_holds_the_labelled_kitti_training_frames(fake_root):
    pool = get_datamodule("pool", pool="driving", root=str(fake_root), strip_height=9, max_disparity=8)
    pool.setup("test")
    names = [p.name for p in pool.pairs("test")]
    assert names == [
        "kitti2012/training/000000_10",
        "kitti2012/training/000001_10",
        "kitti2012/training/000002_10",
        "kitti2015/training/000000_10",
        "kitti2015/training/000001_10",
    ]
    assert all(p.load().has_gt for p in pool.pairs("test")) and pool.left_out == []
    assert list_pools() == ["driving", "indoor"]


def test_indoor_pool_reads_every_layout_and_leaves_out_a_gt_that_does_not_fit(fresh_root, fake_module, caplog):
    root = _indoor_root(fresh_root, fake_module)
    # Monopoly's GT a quarter too large: 7.5 px where the views are 6 apart (fits better than d = 0, not best)
    disp = root / "middlebury" / "2006" / "thirdsize" / "Monopoly" / "disp1.png"
    cv2.imwrite(str(disp), np.round(cv2.imread(str(disp), cv2.IMREAD_UNCHANGED) * 1.25).astype(np.uint8))
    # and Baby1's at twice its scale, which the loader itself refuses (no better than d = 0)
    disp = root / "middlebury" / "2006" / "thirdsize" / "Baby1" / "disp1.png"
    cv2.imwrite(str(disp), cv2.imread(str(disp), cv2.IMREAD_UNCHANGED) * 2)
    pool = PoolDataModule(pool="indoor", root=str(root), max_disparity=12)
    with caplog.at_level(logging.WARNING, logger="datamodules.pools"):
        pairs = pool.pairs("val")
    names = [p.name for p in pairs]
    assert names == ["middlebury/tsukuba", "middlebury2014/Motorcycle-quarter", "middlebury/Dolls"]
    assert [name for name, _ in pool.left_out] == ["middlebury/Baby1", "middlebury/Monopoly"]
    # the test split holds the same pairs, checked once: no second warning, no second entry
    assert [p.name for p in pool.pairs("test")] == names and len(pool.left_out) == 2
    baby, monopoly = [r.getMessage() for r in caplog.records if "left out" in r.getMessage()]
    assert "middlebury/Baby1 left out: middlebury/Baby1: ground truth" in baby and "no better than disparity 0" in baby
    assert "middlebury/Monopoly left out: its GT does not fit its images" in monopoly and "at d = 0" in monopoly
    # the 2005 half-size GT is read at d = v / 2, the 2006 third-size at v / 3: both fit
    dolls = pairs[2].load()
    assert np.all(dolls.disparity[dolls.valid] == 5) and gt_fits(dolls)[0]
    # scored on non-occluded pixels (derived from the GT where the scene ships no mask) and on all GT pixels
    assert dolls.nonocc.sum() <= dolls.valid.sum()


def test_pool_refuses_training_an_unknown_name_and_an_empty_root(tmp_path, fake_root):
    with pytest.raises(DataError, match=r"unknown validation pool 'outdoor'; valid: driving, indoor"):
        PoolDataModule(pool="outdoor")
    with pytest.raises(DataError, match="only evaluates"):
        PoolDataModule(pool="driving", root=str(fake_root)).pairs("train")
    with pytest.raises(FileNotFoundError, match=str(tmp_path / "kitti2012")):
        PoolDataModule(pool="driving", root=str(tmp_path)).pairs("test")


def test_a_mixture_evaluating_on_a_pool_drops_every_training_pair_showing_a_pool_image(fresh_root):
    # a folder of training pairs, one of which is a pool image (KITTI 2015 000000's views, copied)
    folder = fresh_root / "mine"
    shutil.copytree(fresh_root / "folder", folder)
    training = fresh_root / "kitti2015" / "training"
    shutil.copy(training / "image_2" / "000000_10.png", folder / "scene_c_im0.png")
    (folder / "scene_c").mkdir()
    shutil.move(folder / "scene_c_im0.png", folder / "scene_c" / "im0.png")
    shutil.copy(training / "image_3" / "000000_10.png", folder / "scene_c" / "im1.png")
    mixture = MixtureDataModule(
        [StereoFolderDataModule("mine", max_disparity=8)],
        evaluate=[PoolDataModule(pool="driving", root=".", strip_height=9, max_disparity=8)],
        root=str(fresh_root),
        drop_shared=True,
        strip_height=9,
        lines_per_batch=8,
        block_height=1,
        pairs_per_batch=1,
    )
    mixture.setup("fit")
    assert [p.name for p in mixture.pairs("train")] == ["stereo_folder/scene_a", "stereo_folder/scene_b"]
    assert mixture.dropped == [("stereo_folder/scene_c", "kitti2015/training/000000_10")]
    assert len(mixture.pairs("val")) == 5
