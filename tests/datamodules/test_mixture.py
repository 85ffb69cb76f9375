"""A mixture of datamodules: weighted training draws, evaluation on other sets, images seen in both."""

from __future__ import annotations

import shutil
from collections import Counter

import cv2
import numpy as np
import pytest

from datamodules import (
    DatasetNotFoundError,
    Kitti2015DataModule,
    MixtureDataModule,
    StereoFolderDataModule,
    shared_images,
)

KITTI = dict(max_disparity=8)


def _folder(root: str, **kwargs) -> StereoFolderDataModule:
    return StereoFolderDataModule(root, max_disparity=8, **kwargs)


def test_training_draws_follow_the_member_weights(fake_root):
    # the folder member has 2 pairs, the KITTI one 2 training + 0 testing pairs here
    mixture = MixtureDataModule(
        [_folder(str(fake_root / "folder")), Kitti2015DataModule(str(fake_root / "kitti2015"), **KITTI)],
        weights=[3, 1],
        lines_per_batch=8,
        block_height=2,
        pairs_per_batch=4,
        batches_per_epoch=200,
        strip_height=9,
    )
    mixture.setup("fit")
    train = mixture.pairs("train")
    assert [p.name.split("/")[0] for p in train] == ["stereo_folder", "stereo_folder", "kitti2015", "kitti2015"]
    dataset = mixture.train_dataset()
    drawn = Counter()  # lines drawn per member (draws of one pair in a batch are merged into one group)
    for k in range(200):
        for g in dataset[k]:
            drawn[train[int(g["pair_index"])].name.split("/")[0]] += len(g["rows"])
    share = drawn["stereo_folder"] / sum(drawn.values())
    assert 0.68 < share < 0.82  # 3 : 1 by member, whatever the members' sizes
    # without evaluation members the train members' own validation pairs evaluate
    own = [m.pairs("val") for m in mixture.train]
    assert {p.name for p in mixture.pairs("val")} == {p.name for pairs in own for p in pairs} != set()


def test_evaluation_members_and_relative_roots(fake_root):
    mixture = MixtureDataModule(
        [_folder("folder")],
        evaluate=[Kitti2015DataModule("kitti2015", **KITTI)],
        root=str(fake_root),
        lines_per_batch=4,
        block_height=1,
        pairs_per_batch=1,
    )
    mixture.setup("fit")
    assert [p.name.split("/")[0] for p in mixture.pairs("train")] == ["stereo_folder", "stereo_folder"]
    assert [p.name for p in mixture.pairs("val")] == ["kitti2015/training/000000_10", "kitti2015/training/000001_10"]
    assert mixture.shared == []
    mixture.setup("test")
    assert len(mixture.pairs("test")) == 2


def test_a_test_image_that_also_trains_is_reported_or_dropped(fake_root, tmp_path):
    # the same picture as a training pair, re-encoded as JPEG under another name
    copy = tmp_path / "copy"
    for scene in ("scene_a",):
        (copy / scene).mkdir(parents=True)
        for view in ("im0", "im1"):
            image = cv2.imread(str(fake_root / "folder" / scene / f"{view}.png"), cv2.IMREAD_UNCHANGED)
            cv2.imwrite(str(copy / scene / f"{view}.jpg"), image, [cv2.IMWRITE_JPEG_QUALITY, 95])
    shutil.copy(fake_root / "folder" / "scene_a" / "disp0.pfm", copy / "scene_a" / "disp0.pfm")
    evaluate = [_folder(str(copy), left="*/im0.jpg", right="*/im1.jpg", disparity="*/disp0.pfm")]
    mixture = MixtureDataModule(
        [_folder(str(fake_root / "folder"))], evaluate=evaluate, lines_per_batch=4, block_height=1, pairs_per_batch=1
    )
    mixture.setup("fit")
    (test_name,) = [p.name for p in mixture.pairs("val")]
    assert mixture.shared == [(test_name, "stereo_folder/scene_a")]
    dropping = MixtureDataModule(
        [_folder(str(fake_root / "folder"))],
        evaluate=evaluate,
        lines_per_batch=4,
        block_height=1,
        pairs_per_batch=1,
        drop_shared=True,
    )
    dropping.setup("fit")
    assert [p.name for p in dropping.pairs("train")] == ["stereo_folder/scene_b"]
    assert len(dropping.dropped) == 1 and dropping.dropped[0][0] == "stereo_folder/scene_a" and dropping.shared == []


def test_shared_images_tells_different_scenes_apart(fake_root):
    one = _folder(str(fake_root / "folder"))
    one.setup("fit")
    a, b = one.pairs("train")
    assert shared_images([a], [b]) == []
    assert shared_images([a], [a]) == [(a.name, a.name)]  # the same file


def test_bad_mixtures_name_the_member(fake_root, tmp_path):
    folder = lambda: _folder(str(fake_root / "folder"))  # noqa: E731
    with pytest.raises(
        ValueError, match=r"weight -1 of member 1 \(StereoFolderDataModule.*must be a finite number >= 0"
    ):
        MixtureDataModule([folder(), folder()], weights=[1, -1])
    with pytest.raises(ValueError, match=r"every weight is zero"):
        MixtureDataModule([folder(), folder()], weights=[0, 0])
    with pytest.raises(ValueError, match=r"1 weight\(s\) for 2 train member\(s\)"):
        MixtureDataModule([folder(), folder()], weights=[1])
    with pytest.raises(ValueError, match="at least one"):
        MixtureDataModule([])
    with pytest.raises(DatasetNotFoundError, match="nowhere"):
        MixtureDataModule([folder(), _folder(str(tmp_path / "nowhere"))]).setup("fit")
    (tmp_path / "empty").mkdir()
    # a member whose patterns match nothing fails with its own message, naming the folder
    with pytest.raises(DatasetNotFoundError, match="empty"):
        MixtureDataModule([folder(), _folder(str(tmp_path / "empty"))]).setup("fit")
    weights_zero_for_one = MixtureDataModule(
        [folder(), folder()], weights=[0, 2], lines_per_batch=4, block_height=1, pairs_per_batch=1
    )
    weights_zero_for_one.setup("fit")
    probabilities = np.asarray(weights_zero_for_one.pair_weights())
    assert probabilities[:2].sum() == 0 and probabilities[2:].sum() > 0


def test_every_training_pair_showing_a_test_image_is_found(fake_root, tmp_path):
    # the same scene twice in training (a copy under another folder): both are found, and drop_shared drops both
    shutil.copytree(fake_root / "folder", tmp_path / "again")
    one, again = _folder(str(fake_root / "folder")), _folder(str(tmp_path / "again"))
    one.setup("fit")
    again.setup("fit")
    a, b = one.pairs("train")
    a2, _ = again.pairs("train")
    assert shared_images([a, a2, b], [a]) == [(a.name, a.name)]
    assert shared_images([a, a2, b], [a], every=True) == [(a.name, a.name), (a.name, a2.name)]
    evaluate = [_folder(str(fake_root / "folder"), left="*/im0.png", right="*/im1.png")]
    mixture = MixtureDataModule(
        [_folder(str(fake_root / "folder")), _folder(str(tmp_path / "again"))],
        evaluate=evaluate,
        lines_per_batch=4,
        block_height=1,
        pairs_per_batch=1,
        drop_shared=True,
    )
    with pytest.raises(ValueError, match="no training pair left"):
        mixture.setup("fit")  # every pair of both members shows an evaluation image
