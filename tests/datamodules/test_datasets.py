"""The dataset datamodules on fake trees in each official layout (tests/data/make_fake_datasets.py)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import datamodules as dm
from datamodules import (
    DataError,
    DatasetNotFoundError,
    Kitti2012DataModule,
    Kitti2015DataModule,
    KittiDataModule,
    LazyStereoPair,
    MiddleburyDataModule,
    StereoFolderDataModule,
    StereoPair,
    UnreadableFileError,
    check_max_disparity,
    photometric_error,
)

KITTI = {"max_disparity": 16}  # the fake images are 80 px wide: the default 228 would not fit


def names(pairs):
    return [p.name for p in pairs]


def assert_gt_fits(pair, atol=1e-3):
    # the fake right view is the left shifted by the GT: zero error at d = GT, large at d = 0
    assert photometric_error(pair) < atol
    assert photometric_error(pair, 0.0) > 20


# -- registry and construction ----------------------------------------------------------------------


def test_registry_names_and_errors():
    assert dm.list_datamodules() == sorted(
        [
            "motorcycle",
            "kitti2012",
            "kitti2015",
            "kitti2012_ext",
            "kitti2015_ext",
            "middlebury",
            "mixture",
            "pool",
            "stereo_folder",
            "synthetic",
        ]
    )
    with pytest.raises(ValueError, match=r"unknown datamodule 'kitti'; valid: kitti2012, kitti2012_ext, "):
        dm.get_datamodule("kitti")
    assert dm.get_datamodule("kitti2012_ext", root="x").use_multiview is True
    assert dm.get_datamodule("kitti2015_ext", root="x").use_multiview is True
    assert dm.get_datamodule("kitti2015", root="x").use_multiview is False
    assert Kitti2012DataModule("x").max_disparity == 228 and Kitti2015DataModule("x").max_disparity == 230


@pytest.mark.parametrize("name", ["kitti2012", "kitti2015", "kitti2012_ext", "middlebury", "stereo_folder"])
def test_missing_root_raises_in_setup_not_init(tmp_path, name):
    root = tmp_path / "nowhere"
    module = dm.get_datamodule(name, root=str(root), max_disparity=8)  # no I/O here
    with pytest.raises(DatasetNotFoundError, match="dataset root .*nowhere.* not found") as info:
        module.setup("fit")
    assert isinstance(info.value, FileNotFoundError)
    assert "Expected" in str(info.value) and "<root>/" in str(info.value)  # the layout is spelled out


@pytest.mark.integration
def test_import_does_not_load_ssdm_lightning():
    # every public name loaded (the package imports its submodules on first use)
    code = (
        "import sys, datamodules; from datamodules import *; datamodules.DATAMODULES; "
        "print('ssdm_lightning' in sys.modules or any(m.startswith('ssdm_lightning.') for m in sys.modules))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        cwd=Path(__file__).resolve().parents[2],
    )
    assert out.stdout.strip() == "False"


def test_the_package_loads_each_name_from_its_module_on_first_use():
    import datamodules
    from datamodules import folder, formats

    assert datamodules.StereoFolderDataModule is folder.StereoFolderDataModule
    assert datamodules.read_gray is formats.read_gray and "read_gray" in dir(datamodules)
    assert datamodules.DATAMODULES.lookup("stereo_folder") is folder.StereoFolderDataModule
    assert set(datamodules.__all__) <= set(dir(datamodules))
    assert all(getattr(datamodules, name) is not None for name in datamodules.__all__)  # each resolves
    with pytest.raises(AttributeError, match="has no attribute 'StereoFolder'"):
        datamodules.StereoFolder  # noqa: B018


# -- KITTI ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("release, named", [("kitti2012", Kitti2012DataModule), ("kitti2015", Kitti2015DataModule)])
def test_kitti_one_class_over_the_release_layout(fake_root, release, named):
    # the registered names are KittiDataModule with the release set: same pairs, files and range
    root = str(fake_root / release)
    generic, registered = KittiDataModule(root, release=release, **KITTI), named(root, **KITTI)
    assert isinstance(registered, KittiDataModule) and registered.release == release
    assert [(p.name, p.files) for p in generic.pairs("train")] == [(p.name, p.files) for p in registered.pairs("train")]
    assert generic.dataset == registered.dataset == release and generic.layout == registered.layout
    assert KittiDataModule(root, release=release).max_disparity == named(root).max_disparity  # 228 / 230
    with pytest.raises(ValueError, match=r"unknown KITTI release 'kitti2016'; valid: \['kitti2012', 'kitti2015'\]"):
        KittiDataModule(root, release="kitti2016")


def test_max_disparity_has_one_range_check():
    assert check_max_disparity(np.int64(5), 10) == 5 and type(check_max_disparity(np.int64(5))) is int
    for bad, width, message in [
        (0, None, "must be an int >= 1, got 0"),
        (True, None, "got True"),
        (2.5, 10, "got 2.5"),
        (10, 10, r"p: max_disparity 10 must be in \[1, image width 10\)"),
        (0, 10, r"max_disparity 0 must be in \[1, image width 10\)"),
    ]:
        with pytest.raises(DataError, match=message):
            check_max_disparity(bad, width, "p" if width else None)
    # every pair goes through it: in-memory, lazy, and a datamodule's override
    image = np.zeros((4, 10), np.float32)
    with pytest.raises(DataError, match=r"mem: max_disparity 10 must be in \[1, image width 10\)"):
        StereoPair("mem", image, image, 10)
    with pytest.raises(DataError, match=r"lazy: max_disparity 0 must be in \[1, image width 10\)"):
        LazyStereoPair("lazy", (4, 10), 0, lambda: image, lambda: image)


def test_kitti2012_pairs_gt_and_gray_fallback(fake_root):
    module = Kitti2012DataModule(str(fake_root / "kitti2012"), **KITTI)
    module.setup("fit")
    train, val = module.pairs("train"), module.pairs("val")
    assert names(train) == [f"kitti2012/training/00000{k}_10" for k in range(3)]
    assert names(val) == names(train) and all(p.has_gt for p in val)
    # gray image_0/1 where both exist (000000 only), else the colour views
    assert "/image_0/000000_10.png" in train[0].files[0] and "/image_1/" in train[0].files[1]
    assert "/colored_0/000001_10.png" in train[1].files[0]
    for pair in val:
        loaded = pair.load()
        assert loaded.max_disparity == 16 and loaded.left.dtype == np.float32
        assert_gt_fits(loaded)
        # disp_noc zeroes columns 40..43: valid there (disp_occ), not non-occluded
        assert loaded.valid[:, 40:44].all() and not loaded.nonocc[:, 40:44].any()
        assert loaded.nonocc[:, 44:].all()
    assert val[1].load().disparity[0, -1] == 5.0  # DISPARITIES[1], d = v / 256
    assert module.pairs("predict") and names(module.pairs("predict"))[0] == "kitti2012/testing/000000_10"


def test_kitti2012_test_images_and_multiview(fake_root):
    module = dm.get_datamodule("kitti2012_ext", root=str(fake_root / "kitti2012"), use_test_images=True, **KITTI)
    module.setup("fit")
    train = names(module.pairs("train"))
    assert train[:5] == [f"kitti2012/training/00000{k}_10" for k in range(3)] + [
        f"kitti2012/testing/00000{k}_10" for k in range(2)
    ]
    multiview = train[5:]
    # frames 00..20 minus the main 10, minus 05 whose right view is missing
    expected = [f"kitti2012/training/000000_{k:02d}" for k in range(21) if k not in (5, 10)]
    assert multiview == expected and len(multiview) == 19
    by_name = {p.name: p for p in module.pairs("train")}
    assert "/image_0/000000_00.png" in by_name["kitti2012/training/000000_00"].files[0]
    assert "/colored_0/000000_02.png" in by_name["kitti2012/training/000000_02"].files[0]
    assert not by_name["kitti2012/training/000000_02"].has_gt
    # multi-view pairs are real pairs: the right view is the left shifted by 4
    pair = by_name["kitti2012/training/000000_02"].load()
    np.testing.assert_allclose(pair.left[:, 4:20], pair.right[:, 0:16], atol=1e-3)
    assert names(module.pairs("val")) == train[:3]


def test_kitti2015_layout_and_multiview(fake_root):
    module = Kitti2015DataModule(str(fake_root / "kitti2015"), use_multiview=True, **KITTI)
    module.setup("fit")
    train = names(module.pairs("train"))
    assert train[:2] == ["kitti2015/training/000000_10", "kitti2015/training/000001_10"]
    assert train[2:] == [f"kitti2015/training/000001_{k:02d}" for k in range(20) if k != 10]  # 20 lacks image_2
    for pair in module.pairs("val"):
        assert_gt_fits(pair)
        assert not pair.load().nonocc[:, 10:12].any()


def test_multiview_absent_is_an_error(fresh_root):
    for path in (fresh_root / "kitti2015" / "training").glob("*/000001_[0-9][0-9].png"):
        if not path.name.endswith("_10.png"):
            path.unlink()
    module = Kitti2015DataModule(str(fresh_root / "kitti2015"), use_multiview=True, **KITTI)
    with pytest.raises(DatasetNotFoundError, match="multi-view extension"):
        module.setup("fit")


def test_validation_choices(fake_root):
    root = str(fake_root / "kitti2012")
    module = Kitti2012DataModule(root, val_names=["000002", "kitti2012/training/000000_10"], **KITTI)
    assert names(module.pairs("val")) == ["kitti2012/training/000002_10", "kitti2012/training/000000_10"]
    assert len(module.pairs("train")) == 3  # transductive by default
    module = Kitti2012DataModule(root, val_names=["000001"], train_on_val=False, **KITTI)
    assert names(module.pairs("train")) == ["kitti2012/training/000000_10", "kitti2012/training/000002_10"]
    module = Kitti2012DataModule(root, num_val=2, seed=3, **KITTI)
    first = names(module.pairs("val"))
    assert len(first) == 2 and first == names(Kitti2012DataModule(root, num_val=2, seed=3, **KITTI).pairs("val"))
    with pytest.raises(ValueError, match=r"unknown name '000009'; available: \['000000', '000001', '000002'\]"):
        Kitti2012DataModule(root, val_names=["000009"], **KITTI).setup("validate")
    with pytest.raises(ValueError, match=r"num_val must be in \[1, 3\]"):
        Kitti2012DataModule(root, num_val=9, **KITTI).setup("validate")


def test_unlabelled_validation_is_capped_and_spread(tmp_path, caplog):
    # a rig's video: thousands of frames without GT would all be embedded at every validation
    import cv2

    rng = np.random.default_rng(0)
    for k in range(12):
        for side in ("left", "right"):
            cv2.imwrite(str(tmp_path / f"frame{k:02d}_{side}.png"), rng.integers(0, 255, (8, 16), dtype=np.uint8))
    kw = {"left": "*_left.png", "right": "*_right.png", "max_disparity": 4}
    with caplog.at_level("WARNING", logger="datamodules.files"):
        module = StereoFolderDataModule(str(tmp_path), **kw)
        val = names(module.pairs("val"))
    # evenly spaced over the sorted frames, first and last included
    assert val == [f"stereo_folder/frame{k:02d}" for k in (0, 2, 3, 5, 6, 8, 9, 11)]
    assert "validating on 8 of the 12 pairs" in caplog.text
    assert len(module.pairs("train")) == 12
    # the cap is validation's: prediction gives a map for every pair, without the warnings (it predicted 8 of 12)
    caplog.clear()
    with caplog.at_level("WARNING", logger="datamodules.files"):
        predicted = StereoFolderDataModule(str(tmp_path), max_unlabelled_val=3, **kw).pairs("predict")
    assert names(predicted) == [f"stereo_folder/frame{k:02d}" for k in range(12)] and not caplog.text
    assert len(StereoFolderDataModule(str(tmp_path), max_unlabelled_val=3, **kw).pairs("test")) == 12  # ssdm test: all
    chosen = StereoFolderDataModule(str(tmp_path), num_val=5, **kw)
    assert names(chosen.pairs("predict")) == names(chosen.pairs("val")) and len(chosen.pairs("val")) == 5
    held_out = StereoFolderDataModule(str(tmp_path), max_unlabelled_val=3, train_on_val=False, **kw)
    assert names(held_out.pairs("val")) == [f"stereo_folder/frame{k:02d}" for k in (0, 6, 11)]
    assert len(held_out.pairs("train")) == 9
    assert len(StereoFolderDataModule(str(tmp_path), max_unlabelled_val=None, **kw).pairs("val")) == 12
    # the user's own choice wins over the cap
    assert len(StereoFolderDataModule(str(tmp_path), num_val=10, **kw).pairs("val")) == 10
    assert names(StereoFolderDataModule(str(tmp_path), val_names=["frame04"], **kw).pairs("val")) == [
        "stereo_folder/frame04"
    ]
    with pytest.raises(ValueError, match="max_unlabelled_val must be at least 1"):
        StereoFolderDataModule(str(tmp_path), max_unlabelled_val=0, **kw)


def test_use_test_images_without_testing_folder(fresh_root):
    shutil.rmtree(fresh_root / "kitti2015" / "testing")
    module = Kitti2015DataModule(str(fresh_root / "kitti2015"), use_test_images=True, **KITTI)
    with pytest.raises(DatasetNotFoundError, match="use_test_images=True but no test-set pairs"):
        module.setup("fit")
    # without it, predict falls back to the validation pairs
    module = Kitti2015DataModule(str(fresh_root / "kitti2015"), **KITTI)
    assert names(module.pairs("predict")) == names(module.pairs("val"))


# -- bad input: each a clear error in setup ---------------------------------------------------------


def test_missing_view_names_count_and_first_path(fresh_root):
    training = fresh_root / "kitti2012" / "training"
    (training / "colored_1" / "000001_10.png").unlink()
    (training / "colored_1" / "000002_10.png").unlink()
    module = Kitti2012DataModule(str(fresh_root / "kitti2012"), **KITTI)
    with pytest.raises(
        DatasetNotFoundError, match=r"2 expected file\(s\) missing .* the first: '.*colored_1/000001_10\.png'"
    ) as info:
        module.setup("fit")
    assert "colored_0" in str(info.value)  # the layout


def test_missing_gt_file(fresh_root):
    (fresh_root / "kitti2015" / "training" / "disp_noc_0" / "000001_10.png").unlink()
    with pytest.raises(DatasetNotFoundError, match=r"1 expected file\(s\) missing .*disp_noc_0/000001_10\.png"):
        Kitti2015DataModule(str(fresh_root / "kitti2015"), **KITTI).setup("fit")


def _rewrite(path: Path, shape, dtype=np.uint8):
    import cv2

    cv2.imwrite(str(path), np.zeros(shape, dtype))


def test_size_mismatch(fresh_root):
    _rewrite(fresh_root / "kitti2015" / "training" / "image_3" / "000000_10.png", (24, 81, 3))
    with pytest.raises(
        ValueError,
        match=r"left and right images differ in size: .*image_2/000000_10\.png is 80x24, .*image_3/000000_10\.png is 81x24",
    ):
        Kitti2015DataModule(str(fresh_root / "kitti2015"), **KITTI).setup("fit")


def test_gt_of_wrong_size(fresh_root):
    _rewrite(fresh_root / "kitti2015" / "training" / "disp_occ_0" / "000001_10.png", (23, 80), np.uint16)
    with pytest.raises(ValueError, match=r"ground truth .*disp_occ_0/000001_10\.png is 80x23, its images 80x24"):
        Kitti2015DataModule(str(fresh_root / "kitti2015"), **KITTI).setup("fit")


@pytest.mark.parametrize(
    "target", ["kitti2012/training/colored_1/000002_10.png", "middlebury/2014/Gamma-perfect/disp0.pfm"]
)
def test_truncated_file(fresh_root, target):
    path = fresh_root / target
    path.write_bytes(path.read_bytes()[:-40])
    if target.startswith("kitti"):
        module = Kitti2012DataModule(str(fresh_root / "kitti2012"), **KITTI)
    else:
        module = MiddleburyDataModule(str(fresh_root / "middlebury"), resolution="Q")
    with pytest.raises(UnreadableFileError, match=f"{path.name}: truncated"):
        module.setup("fit")


def test_corrupt_png_body_is_named_when_decoded(fresh_root):
    path = fresh_root / "kitti2015" / "training" / "image_2" / "000000_10.png"
    raw = bytearray(path.read_bytes())
    raw[60:200] = bytes(140)  # header and IEND intact, image data broken
    path.write_bytes(bytes(raw))
    module = Kitti2015DataModule(str(fresh_root / "kitti2015"), **KITTI)
    module.setup("fit")  # headers are fine
    with pytest.raises(UnreadableFileError, match=r"image_2/000000_10\.png"):
        module.pairs("val")[0].load()


def test_max_disparity_not_below_width(fake_root):
    with pytest.raises(ValueError, match=r"max_disparity 228 must be in \[1, image width 80\)"):
        Kitti2012DataModule(str(fake_root / "kitti2012")).setup("fit")
    with pytest.raises(ValueError, match=r"max_disparity 80 must be in \[1, image width 80\)"):
        Kitti2015DataModule(str(fake_root / "kitti2015"), max_disparity=80).setup("fit")


def test_nothing_is_written_into_the_data_folder(fake_root):
    def snapshot():
        return {(p, p.stat().st_size, p.stat().st_mtime_ns) for p in fake_root.rglob("*")}

    before = snapshot()
    for module in (
        Kitti2012DataModule(str(fake_root / "kitti2012"), use_multiview=True, use_test_images=True, **KITTI),
        MiddleburyDataModule(str(fake_root / "middlebury"), resolution="Q", block_height=1),  # 24-row fakes
        StereoFolderDataModule(str(fake_root / "folder"), disparity="*/disp0.pfm", max_disparity=8),
    ):
        module.setup("fit")
        next(iter(module.train_dataloader()))
        for _ in module.val_dataloader():
            pass
    assert snapshot() == before


# -- Middlebury -------------------------------------------------------------------------------------


def test_middlebury_layouts(fake_root):
    module = MiddleburyDataModule(str(fake_root / "middlebury"), resolution="Q", use_test_images=True, block_height=1)
    module.setup("fit")
    pairs = {p.name: p for p in module.pairs("train")}
    assert sorted(pairs) == sorted(
        [
            "middlebury/2005/ThirdSize/Art",
            "middlebury/2014/Gamma-perfect",
            "middlebury/MiddEval3/trainingQ/Alpha",
            "middlebury/v2/tsukuba",
            "middlebury/MiddEval3/testQ/Beta",
        ]
    )
    # ndisp - 1 from calib.txt, info.txt's maximum for v2, ceil(max GT) otherwise
    ranges = {name: p.max_disparity for name, p in pairs.items()}
    assert ranges == {
        "middlebury/2005/ThirdSize/Art": 4,
        "middlebury/2014/Gamma-perfect": 19,
        "middlebury/MiddEval3/trainingQ/Alpha": 15,
        "middlebury/v2/tsukuba": 15,
        "middlebury/MiddEval3/testQ/Beta": 11,
    }
    val = {p.name: p.load() for p in module.pairs("val")}
    assert "middlebury/MiddEval3/testQ/Beta" not in val and len(val) == 4
    for name, d in (
        ("2005/ThirdSize/Art", 4),
        ("2014/Gamma-perfect", 7),
        ("MiddEval3/trainingQ/Alpha", 5),
        ("v2/tsukuba", 3),
    ):
        pair = val[f"middlebury/{name}"]
        assert_gt_fits(pair)
        assert pair.disparity[pair.valid].min() == pair.disparity.max() == d  # scales right
        assert not pair.valid[:, :d].any() and pair.valid[:, d:].all()  # inf / 0 = unknown
    alpha = val["middlebury/MiddEval3/trainingQ/Alpha"]
    assert not alpha.nonocc[:, 20:24].any() and alpha.nonocc[:, 24:].all()  # mask 128 = occluded
    tsukuba = val["middlebury/v2/tsukuba"]
    assert not tsukuba.nonocc[:, 30:33].any() and tsukuba.nonocc[:, 33:].all()
    assert names(module.pairs("predict")) == ["middlebury/MiddEval3/testQ/Beta"]


def test_middlebury_resolution_families_and_scale(fake_root):
    root = str(fake_root / "middlebury")
    half = MiddleburyDataModule(root, resolution="H")
    assert "middlebury/MiddEval3/trainingQ/Alpha" not in names(half.pairs("train"))
    only = MiddleburyDataModule(root, resolution="Q", families=["2001"])
    assert names(only.pairs("train")) == ["middlebury/v2/tsukuba"]
    scaled = MiddleburyDataModule(root, families=["2005"], legacy_disparity_scale=1.5)
    assert scaled.pairs("val")[0].load_gt()[0].max() == 8.0  # 12 / 1.5
    with pytest.raises(DataError, match="Art/disp1.png fits the images no better than disparity 0"):
        scaled.pairs("val")[0].load()  # (the scene's true scale is 3: 8 px misses every match)
    with pytest.raises(ValueError, match=r"unknown Middlebury families \['2003'\]"):
        MiddleburyDataModule(root, families=["2003"])
    with pytest.raises(
        DatasetNotFoundError,
        match=r"no scene folder found .*MiddEval3 folders found: \['testQ', 'trainingQ'\]; resolution='F'",
    ):
        MiddleburyDataModule(str(fake_root / "middlebury" / "MiddEval3"), resolution="F").setup("fit")


def test_middlebury_scene_without_range(fresh_root):
    scene = fresh_root / "middlebury" / "MiddEval3" / "trainingQ" / "Delta"
    scene.mkdir()
    for name in ("im0.png", "im1.png"):
        shutil.copy(fresh_root / "middlebury" / "MiddEval3" / "trainingQ" / "Alpha" / name, scene / name)
    with pytest.raises(ValueError, match=r"trainingQ/Delta: no disparity range known .*set max_disparity"):
        MiddleburyDataModule(str(fresh_root / "middlebury"), resolution="Q").setup("fit")
    module = MiddleburyDataModule(str(fresh_root / "middlebury"), resolution="Q", max_disparity=10)
    assert {p.max_disparity for p in module.pairs("train")} == {10}


# -- stereo folder ----------------------------------------------------------------------------------


@pytest.mark.parametrize("gt", ["pfm", "png"])
def test_stereo_folder(fake_root, gt):
    kwargs = {"disparity": "*/disp0.pfm"} if gt == "pfm" else {"disparity": "*/disp0.png", "disparity_scale": 256.0}
    module = StereoFolderDataModule(str(fake_root / "folder"), nonocc_mask="*/nonocc.png", max_disparity=8, **kwargs)
    module.setup("fit")
    assert names(module.pairs("train")) == ["stereo_folder/scene_a", "stereo_folder/scene_b"]
    for pair in module.pairs("val"):
        assert_gt_fits(pair)
        loaded = pair.load()
        assert not loaded.nonocc[:, 50:52].any() and loaded.valid[:, 50:52].all()


def test_stereo_folder_errors(fresh_root):
    root = fresh_root / "folder"
    with pytest.raises(ValueError, match="max_disparity is required"):
        StereoFolderDataModule(str(root)).setup("fit")
    with pytest.raises(ValueError, match="disparity_scale is required for PNG"):
        StereoFolderDataModule(str(root), disparity="*/disp0.png", max_disparity=8).setup("fit")
    (root / "scene_a" / "im1.png").unlink()
    with pytest.raises(
        DatasetNotFoundError,
        match=r"2 left view\(s\) .* but 1 right file\(s\) .*first file without a partner: '.*scene_a/im0\.png'",
    ):
        StereoFolderDataModule(str(root), max_disparity=8).setup("fit")
    with pytest.raises(DatasetNotFoundError, match=r"missing .*nothing\*\.png"):
        StereoFolderDataModule(str(root), left="nothing*.png", max_disparity=8).setup("fit")


def test_glob_key():
    from datamodules.folder import glob_key

    assert glob_key("**/im0.png", "a/b/im0.png") == ("a/b",)
    assert glob_key("left/*_10.png", "left/000042_10.png") == ("000042",)
    assert glob_key("im?.png", "im7.png") == ("7",)


def test_pair_names_keep_the_literal_start_of_a_file_pattern():
    from datamodules.folder import pair_name

    # the literal ending after the last wildcard goes, a literal start stays (was "orridor" for "c*_left.png")
    assert pair_name("c*_left.png", "corridor_left.png") == "corridor"
    assert pair_name("*_left.png", "corridor_left.png") == "corridor"
    assert pair_name("im?.png", "im7.png") == "im7"
    assert pair_name("left/*_10.png", "left/000042_10.png") == "000042"
    # folders by what their wildcards matched, with "**" matching none too; several wildcards stay one name
    assert pair_name("**/im0.png", "a/b/im0.png") == "a/b"
    assert pair_name("left/**/*.png", "left/x.png") == "x"
    assert pair_name("left/**/*.png", "left/a/x.png") == "a/x"
    assert pair_name("scene_*_cam*_left.png", "scene_3_cam0_left.png") == "scene_3_cam0"
    assert pair_name("left/*", "left/0001.png") == "0001"
    assert pair_name("left.png", "left.png") == "left"


def test_folder_pairs_found_by_a_prefix_pattern_are_named_whole(tmp_path):
    import cv2

    image = (np.arange(24 * 40, dtype=np.uint8).reshape(24, 40) * 7) % 251
    for scene in ("corridor", "cabin", "desk"):
        for side in ("left", "right"):
            cv2.imwrite(str(tmp_path / f"{scene}_{side}.png"), image)
    module = StereoFolderDataModule(str(tmp_path), left="c*_left.png", right="c*_right.png", max_disparity=8)
    assert sorted(pair.name for pair in module.discover("training")) == [
        "stereo_folder/cabin",
        "stereo_folder/corridor",
    ]


# -- what the LightningModule consumes --------------------------------------------------------------


def test_line_triplets_over_lazy_pairs(fake_root):
    module = Kitti2015DataModule(
        str(fake_root / "kitti2015"), lines_per_batch=5, batches_per_epoch=4, block_height=1, pairs_per_batch=1, **KITTI
    )
    module.setup("fit")
    dataset = module.train_dataset()
    dataset.cache_size = 1
    (item,) = dataset[2]  # one group: one pair per batch by default
    assert item["reference"].shape == (5, 1, 9, 80) and item["reference"].dtype == torch.float32
    assert item["disparity"].shape == (5, 80) and item["valid"].dtype == torch.bool
    (again,) = module.train_dataset()[2]
    for key in item:
        torch.testing.assert_close(item[key], again[key])
    for k in range(4):
        dataset[k]
    assert len(dataset._cache) == 1
    pair = module.pairs("train")[int(item["pair_index"])].load()
    left = dm.normalize_image(pair.left)
    rows = item["rows"].numpy()
    np.testing.assert_allclose(item["reference"][:, 0, 4].numpy(), left[rows], rtol=1e-6)
    np.testing.assert_array_equal(item["disparity"].numpy(), pair.disparity[rows])
    batch = next(iter(module.val_dataloader()))
    assert batch["left"].shape == (1, 1, 24, 80) and batch["name"] == ["kitti2015/training/000000_10"]
    assert batch["nonocc"].shape == (1, 24, 80)


def test_lazy_pairs_pickle_for_workers(fake_root):
    import pickle

    module = MiddleburyDataModule(
        str(fake_root / "middlebury"), resolution="Q", lines_per_batch=3, block_height=1, pairs_per_batch=1
    )
    dataset = module.train_dataset()
    copy = pickle.loads(pickle.dumps(dataset))  # what a spawned worker receives
    for key, value in dataset[1][0].items():
        torch.testing.assert_close(copy[1][0][key], value)
    sample = dm.pair_to_sample(module.pairs("val")[0])
    assert sample["left"].shape == (1, 24, 64) and abs(float(sample["left"].mean())) < 1e-5
