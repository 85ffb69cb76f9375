"""benchmarks/disjoint.py's variant columns (pooled descriptors, guided convolutions, shiftable windows) and its table."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

import zoo

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "disjoint.py"


# the columns of every pair's row: the trained WTA, its pipeline, the baselines, and on the edge bands
ROW = {
    "wta": 4.0,
    "pipeline": 3.0,
    "ad_9x9": 8.0,
    "census_9x9": 9.0,
    "sgbm": 5.0,
    "wta_edges": 2.0,
    "ad_9x9_edges": 3.0,
}


def _result(pairs: dict, training: str = "a", **settings) -> dict:
    """What disjoint.table takes: titled "t", no dropped or shared pairs, the variants' ``settings``."""
    return {"title": "t", "training": training, "dropped": [], "shared": [], **settings, "pairs": pairs}


@pytest.fixture(scope="module")
def disjoint(load_script):
    return load_script(SCRIPT)


def test_pooled_metric_keeps_the_weights_and_pools_the_descriptors(disjoint):
    torch.manual_seed(0)
    metric = zoo.MCCNNFstSkip(preset="kitti", features=8).eval()
    pooled = disjoint.pooled_metric(metric, 2)
    assert type(pooled) is zoo.MCCNNFstSkip and pooled.pool_radius == 2 and metric.pool_radius == 0
    assert pooled.receptive_field == metric.receptive_field + 4
    image = torch.randn(1, 1, 12, 20)
    with torch.no_grad():
        expected = torch.nn.functional.normalize(zoo.bilateral_pool(metric.embed(image), image, 2), dim=1)
        torch.testing.assert_close(pooled.embed(image), expected)
    with pytest.raises(SystemExit, match="--pool needs an MC-CNN fst metric, got AbsoluteDifference"):
        disjoint.pooled_metric(zoo.get_model("ad"), 1)


def test_table_has_the_pooled_columns_and_their_ratio(disjoint):
    base = {
        **ROW,
        "wta_pool1": 2.0,
        "wta_pool1_edges": 1.0,
    }
    text = disjoint.table(_result({"p1": base, "p2": {**base, "wta_pool1": 4.0}}, training="a, b", pool=[1]))
    assert "trained WTA, descriptors pooled r1" in text and "pooled r1 / AD" in text
    assert text.count("| p1 |") == 1
    # mean pooled WTA 3.00, its ratio to AD 9x9 3 / 8
    assert "| mean | 4.00 | 3.00 | 8.00 | 9.00 | 5.00 | 2.00 | 3.00 | 3.00 | 1.00 | 0.50 | 0.38 |" in text


def test_guided_metric_keeps_the_weights_and_guides_the_tower(disjoint):
    torch.manual_seed(0)
    metric = zoo.MCCNNFstSkip(preset="kitti", features=8).eval()
    guided = disjoint.guided_metric(metric, 0.5)
    assert type(guided) is zoo.MCCNNFstSkip and guided.tower.guide_gamma == 0.5 and metric.tower.guide_gamma == 0
    image = torch.randn(1, 1, 12, 20)
    with torch.no_grad():
        assert (guided.embed(image) - metric.embed(image)).abs().max() > 1e-3
        torch.testing.assert_close(disjoint.guided_metric(guided, 0).embed(image), metric.embed(image))
    with pytest.raises(SystemExit, match="--guide needs an MC-CNN fst metric, got Census"):
        disjoint.guided_metric(zoo.get_model("census"), 0.5)
    base = {
        **ROW,
        "wta_guide0.5": 2.0,
        "wta_guide0.5_edges": 1.0,
    }
    text = disjoint.table(_result({"p1": base}, guide=[0.5]))
    assert "trained WTA, guided convolutions 0.5" in text and "| guided 0.5 / AD |" in text
    assert "| 2.00 | 1.00 | 0.50 | 0.25 |" in text


def test_table_has_the_shiftable_window_columns_and_their_ratios(disjoint):
    base = {
        **ROW,
        "wta_shift": 2.0,
        "wta_shift_edges": 1.0,
        "ad_9x9_shift": 5.0,
        "census_9x9_shift": 6.0,
        "pipeline_shift": 2.5,
    }
    text = disjoint.table(_result({"p1": base}, shift=5))
    assert "trained WTA after shiftable windows r5" in text and "AD 9x9 after shiftable windows r5" in text
    assert "trained + shiftable windows r5 + pipeline |" in text and "ASW" not in text
    # ... 2 / 8 against the plain AD, 2 / 5 against AD after the same windows
    assert "| 2.00 | 1.00 | 5.00 | 6.00 | 2.50 | 0.50 | 0.25 | 0.40 |" in text
    with_asw = disjoint.table(_result({"p1": {**base, "pipeline_shift_asw": 1.5}}, shift=5))
    assert "trained + shiftable windows r5 + ASW + pipeline" in with_asw and "| 2.50 | 1.50 |" in with_asw


# the shipped mccnn_fst_kitti's model card: WTA bad-3 % on the four KITTI pairs it never saw
SKIP_KITTI_CARD = {
    "kitti2012/training/000000_10": 11.19,
    "kitti2012/training/000001_10": 14.10,
    "kitti2015/training/000000_10": 19.13,
    "kitti2015/training/000001_10": 10.88,
}


@pytest.mark.slow
def test_shipped_driving_weights_hold_on_unseen_kitti_pairs(disjoint):
    # the card's numbers, and the targets on pairs disjoint from training: WTA at most 0.5x AD 9x9 on
    # every pair, the pipeline below OpenCV SGBM on every pair
    import os

    root = os.environ.get("SSDM_DATA_ROOT")
    if not root or not Path(root).is_dir():
        pytest.skip("set SSDM_DATA_ROOT to the real data folder (e.g. /work/shared/data) to run this test")
    config = str(SCRIPT.parents[1] / "configs" / "experiments" / "kitti_disjoint_contrastive_dp.yaml")
    datamodule = disjoint.experiment_datamodule(config, root, "test", ("test",))
    rows = disjoint.score(zoo.pretrained("mccnn_fst_kitti"), datamodule, disjoint._bench_pipeline())
    assert sorted(rows) == sorted(SKIP_KITTI_CARD)
    for name, row in rows.items():
        assert abs(row["wta"] - SKIP_KITTI_CARD[name]) < 0.05, (name, row)
        assert row["wta"] <= 0.5 * row["ad_9x9"] and row["pipeline"] < row["sgbm"], (name, row)


def test_shipped_weights_own_training_images_are_checked_against_the_test_pairs(disjoint, tmp_path):
    # the config's training pairs need not be the weights' own: mccnn_fst_mb's card names MiddEval3 Teddy, which
    # the indoor config leaves out when teddy is a test pair; the header must say the weights saw it
    import argparse

    import cv2
    import numpy as np

    images = disjoint.card_training_images("pretrained:mccnn_fst_mb")
    assert len(images) == 13 and "middlebury/MiddEval3/trainingQ/Teddy/im0.png" in images
    assert len(disjoint.card_training_images("pretrained:mccnn_fst_mb_guided")) == 52  # the 2026-12-18 mixture
    assert disjoint.card_training_images("runs/x/last.ckpt") is None
    rng = np.random.default_rng(0)
    picture = cv2.GaussianBlur((rng.random((60, 90)) * 255).astype(np.uint8), (5, 5), 2)
    (tmp_path / "set").mkdir()
    cv2.imwrite(str(tmp_path / "set" / "seen.png"), picture)
    cv2.imwrite(str(tmp_path / "set" / "other.png"), np.ascontiguousarray(picture[::-1]))
    test_file = tmp_path / "test.jpg"  # the same picture, stored as a JPEG elsewhere
    cv2.imwrite(str(test_file), picture, [cv2.IMWRITE_JPEG_QUALITY, 90])
    test = argparse.Namespace(
        name="bench/scene", files=(str(test_file),), load=lambda: argparse.Namespace(left=cv2.imread(str(test_file), 0))
    )
    own, missing = disjoint.weights_shared(["set/seen.png", "set/other.png", "set/gone.png"], [test], str(tmp_path))
    assert own == [("set/seen.png", "bench/scene")] and missing == ["set/gone.png"]
    base = dict(ROW)
    text = disjoint.table(
        _result(
            {"bench/scene": base},
            training="a, b",
            weights_training="3 images",
            weights_shared=own,
            weights_unchecked=missing,
        )
    )
    assert "The config trains on a, b." in text
    assert (
        "The weights' own training images (model card): 3 images; showing a test image: set/seen.png "
        "(= bench/scene) (1 not under the data root, not checked)."
    ) in text
