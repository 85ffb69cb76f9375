"""Validity masks, dense filling, the one-call ``disparity()`` and the surprises `ssdm predict` refuses."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

import zoo
from datamodules import make_synthetic_pair, read_kitti_disparity, read_pfm
from datamodules.lines import pair_to_sample
from ssdm_lightning.cli.command import main
from ssdm_lightning.cli.predict import expand_pretrained
from ssdm_lightning.inference import PredictOptions, cost_ratio, disparity, predict_pair
from ssdm_lightning.outputs.writers import DisparityWriter, LayoutError
from ssdm_lightning.pipeline import PipelineConfig, run_pipeline

SYNTHETIC = [
    "--data", "synthetic",
    "--trainer.accelerator", "cpu",
    "--trainer.enable_progress_bar", "false",
    "--trainer.logger", "false",
]  # fmt: skip


def _predict_one_pair(data: list[str], out, *extra: str):
    """``ssdm predict --model ad`` of the first pair of ``data`` into ``out``, with ``extra``."""
    return main(
        ["predict", "--model", "ad", *data, "--output_dir", str(out), *extra, "--trainer.limit_predict_batches", "1"]
    )


@pytest.fixture(scope="module")
def synthetic():
    pair = make_synthetic_pair(48, 96, 16, 0)
    sample = pair_to_sample(pair)
    return pair, sample["left"][None], sample["right"][None]


def test_cost_ratio_on_a_hand_volume():
    # cosine01 costs 2 (1 - s): x = 0 has only d = 0 (no alternative: inf); x = 3 prefers d = 1 (cost 0.2)
    s = torch.full((1, 4, 1, 4), 0.5)
    s[0, 1, 0, 3], s[0, 3, 0, 3] = 0.9, 0.6  # costs at x = 3: d0 1.0, d1 0.2, d2 1.0, d3 0.8
    for d in range(4):
        s[0, d, 0, :d] = float("-inf")
    ratio = cost_ratio(s, torch.tensor([[[0.0, 0.0, 0.0, 1.0]]]))
    assert ratio[0, 0, 0] == float("inf")
    assert ratio[0, 0, 3].item() == pytest.approx(0.2 / 0.8)  # rival beyond +-1 of d = 1: d = 3
    assert ratio[0, 0, 1].item() == float("inf")  # d = 0 at x = 1: only d in {0, 1}, both within 1


def test_mask_keeps_right_pixels_and_dense_fills_the_left_border(synthetic):
    pair, left, right = synthetic
    metric = zoo.get_model("ad")
    config = PipelineConfig.preset("middlebury", similarity="negate")  # MC-CNN's: no left-right check
    sparse = predict_pair(metric, left, right, 16, config, PredictOptions(dense=False), "negate")
    dense = predict_pair(metric, left, right, 16, config, PredictOptions(dense=True), "negate")
    # dense=False is MC-CNN's exact preset output
    volume = metric.cost_volume(left, right, 16)
    torch.testing.assert_close(sparse.disparity, run_pipeline(volume, None, left, right, config))
    gt = torch.from_numpy(pair.disparity)[None]
    wrong = (dense.disparity - gt).abs() > 1
    mask = dense.mask
    assert 0.3 < mask.float().mean() < 0.99
    assert wrong[mask].float().mean() < 0.5 * wrong.float().mean()  # the mask keeps the right pixels
    border = torch.zeros_like(mask)
    border[..., :16] = True
    assert mask[border].float().mean() < mask[~border].float().mean()  # the border is mostly invalid
    # the fills change the pixels the mask rejects (the median and bilateral filters after them also touch
    # some neighbours)
    changed = (dense.disparity - sparse.disparity).abs() > 1
    assert changed[~mask].float().mean() > 3 * changed[mask].float().mean()
    assert torch.isfinite(dense.disparity).all()


def _gray_png(path, image):
    assert cv2.imwrite(str(path), image)
    return path


def test_disparity_takes_paths_and_arrays_gray_colour_16_bit(tmp_path, synthetic):
    pair = synthetic[0]
    left8, right8 = (
        np.clip(pair.left, 0, 255).round().astype(np.uint8),
        np.clip(pair.right, 0, 255).round().astype(np.uint8),
    )
    kwargs = dict(weights="ad", pipeline="kitti2015", max_disparity=16, device="cpu", return_mask=True)
    ref, ref_mask = disparity(left8, right8, **kwargs)
    assert ref.shape == (48, 96) and ref.dtype == np.float32 and ref_mask.dtype == bool
    colour = [np.repeat(im[..., None], 3, axis=2) for im in (left8, right8)]
    sixteen = [im.astype(np.uint16) * 257 for im in (left8, right8)]
    paths = [_gray_png(tmp_path / "l.png", left8), _gray_png(tmp_path / "r.png", right8)]
    paths16 = [_gray_png(tmp_path / "l16.png", sixteen[0]), _gray_png(tmp_path / "r16.png", sixteen[1])]
    for inputs in (sixteen, paths, paths16):
        d, m = disparity(*inputs, **kwargs)
        np.testing.assert_array_equal(d, ref)
        np.testing.assert_array_equal(m, ref_mask)
    d, m = disparity(*colour, **kwargs)  # luma of equal channels: the gray image up to float rounding
    np.testing.assert_allclose(d, ref, atol=1e-4)
    assert (m == ref_mask).mean() > 0.99
    d, volume = disparity(left8, right8, "ad", None, 16, return_cost_volume=True)
    assert volume.shape == (17, 48, 96) and d.shape == (48, 96)


def test_shipped_weights_are_read_once_per_process_and_checkpoints_every_call(tmp_path, synthetic, monkeypatch):
    from ssdm_lightning.inference import api

    api._shipped_metric.cache_clear()
    reads: list[str] = []
    real = zoo.pretrained
    monkeypatch.setattr(zoo, "pretrained", lambda name, **kw: reads.append(name) or real(name, **kw))
    pair = synthetic[0]
    first = disparity(pair.left, pair.right, "mccnn_fst_kitti_9x9", None, 16, device="cpu")
    second = disparity(pair.left, pair.right, "mccnn_fst_kitti_9x9", None, 16, device="cpu")
    np.testing.assert_array_equal(first, second)
    assert reads == ["mccnn_fst_kitti_9x9"]
    # the copy load_weights returns is the caller's own: changing it leaves disparity()'s alone
    own, _ = api.load_weights("mccnn_fst_kitti_9x9")
    torch.nn.init.zeros_(own.tower.convs[0].weight)
    np.testing.assert_array_equal(
        disparity(pair.left, pair.right, "mccnn_fst_kitti_9x9", None, 16, device="cpu"), first
    )
    api._shipped_metric.cache_clear()


def test_disparity_with_a_workspace_keeps_its_buffers_and_gives_the_same_maps(synthetic):
    from ssdm_lightning.pipeline import PipelineWorkspace
    from ssdm_lightning.pipeline.sgm import padded_disparities

    pair = synthetic[0]
    workspace = PipelineWorkspace()
    alone = disparity(pair.left, pair.right, "ad", "kitti2015", 16, device="cpu", return_mask=True)
    for _ in range(2):  # the second call reuses the first one's buffers
        streamed = disparity(
            pair.left, pair.right, "ad", "kitti2015", 16, device="cpu", return_mask=True, workspace=workspace
        )
        for a, b in zip(streamed, alone):
            np.testing.assert_array_equal(a, b)
    kept = dict(workspace._buffers)
    padded = {"costs": padded_disparities(17)}  # the compiled SGM's costs: D+1 rounded up to whole vectors
    assert kept and all(buffer.shape[-1] == padded.get(name, 17) for name, buffer in kept.items())  # (.., H, W, D+1)
    assert "similarity" in kept  # the metric's volume too, not only the pipeline's scratch
    disparity(pair.left, pair.right, "ad", "kitti2015", 16, device="cpu", workspace=workspace)
    assert all(workspace._buffers[name] is buffer for name, buffer in kept.items())
    workspace.clear()


def test_a_returned_volume_is_never_the_workspaces_buffer(synthetic):
    """With ``return_cost_volume`` the volume goes to the caller: the next call must not write into it."""
    from ssdm_lightning.pipeline import PipelineWorkspace

    pair = synthetic[0]
    workspace = PipelineWorkspace()
    _, volume = disparity(pair.left, pair.right, "ad", None, 16, device="cpu", return_cost_volume=True,
                          workspace=workspace)  # fmt: skip
    before = np.array(volume, copy=True)
    disparity(pair.right, pair.left, "ad", None, 16, device="cpu", workspace=workspace)  # another volume
    np.testing.assert_array_equal(volume, before)
    workspace.clear()


def test_disparity_rejects_untrained_and_unknown_weights(synthetic):
    pair = synthetic[0]
    with pytest.raises(ValueError, match="untrained network"):
        disparity(pair.left, pair.right, weights="mccnn_fst")
    with pytest.raises(ValueError, match="unknown weights 'nope'.*mccnn_fst_kitti"):
        disparity(pair.left, pair.right, weights="nope")
    with pytest.raises(ValueError, match="differ in size"):
        disparity(pair.left, pair.right[:, :50], weights="ad")
    # one NaN would make the normalised image NaN everywhere and every disparity 0: refused, naming it
    holed = pair.right.astype(np.float32).copy()
    holed[7, 11], holed[9, 2] = np.nan, np.inf
    with pytest.raises(
        ValueError, match=r"right image: 2 of 4608 pixels are NaN or infinite \(the first at row 7, column 11\)"
    ):
        disparity(pair.left, holed, weights="ad")


@pytest.mark.parametrize("value", [16.9, True, float("nan"), "16"])
def test_disparity_refuses_a_max_disparity_that_is_not_an_int(synthetic, value):
    pair = synthetic[0]  # 16.9 was truncated to 16, True taken as 1, NaN "cannot convert float NaN to integer"
    with pytest.raises(ValueError, match=r"disparity\(\): max_disparity must be an int >= 1, got"):
        disparity(pair.left, pair.right, weights="ad", max_disparity=value)


def test_disparity_refuses_an_image_smaller_than_the_receptive_field(synthetic):
    pair = synthetic[0]
    with pytest.raises(ValueError, match="is 40x5 .*smaller than the receptive field 11x11"):
        disparity(pair.left[:5, :40], pair.right[:5, :40], weights="mccnn_fst_mb", pipeline=None, max_disparity=8)


@pytest.mark.parametrize("weights", ["ad", "mccnn_fst_kitti"])
def test_a_flat_pair_has_no_valid_pixel(weights):
    flat = np.full((40, 60), 100, np.uint8)  # every cost 0: the ratio 0 / 0 counted as confident (97%)
    for pipeline in (None, "kitti2015"):
        _, mask = disparity(flat, flat, weights, pipeline, max_disparity=8, device="cpu", return_mask=True)
        assert not mask.any()


def test_a_pfm_image_with_nan_pixels_is_refused(tmp_path, synthetic):
    from datamodules import write_pfm

    pair = synthetic[0]
    for name, block in (("block", (slice(2, 12), slice(2, 12))), ("all", (slice(None), slice(None)))):
        image = pair.left.astype(np.float32).copy()
        image[block] = np.nan
        write_pfm(tmp_path / f"{name}.pfm", image)  # read_pfm made NaN 0: all-NaN gave d = 0, 99% "valid"
        with pytest.raises(ValueError, match=f"{name}.pfm: .* pixels are NaN or infinite"):
            disparity(str(tmp_path / f"{name}.pfm"), pair.right, weights="ad", max_disparity=8)


def test_a_folder_given_as_weights_says_so(tmp_path, synthetic):
    pair = synthetic[0]
    (tmp_path / "run" / "checkpoints").mkdir(parents=True)
    for weights in (tmp_path / "run", tmp_path / "run.ckpt"):
        weights.mkdir(exist_ok=True)
        with pytest.raises(ValueError, match="is a folder"):
            disparity(pair.left, pair.right, weights=str(weights), max_disparity=8)


def test_predict_equals_disparity_call(tmp_path, monkeypatch, synthetic):
    """`ssdm predict` on a folder of pairs and `disparity()` on the same files give the same numbers."""
    pair = synthetic[0]
    scene = tmp_path / "data" / "scene_a"
    scene.mkdir(parents=True)
    left8 = np.clip(pair.left, 0, 255).round().astype(np.uint8)
    right8 = np.clip(pair.right, 0, 255).round().astype(np.uint8)
    _gray_png(scene / "im0.png", left8)
    _gray_png(scene / "im1.png", right8)
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "out"
    main([
        "predict", "--model.pretrained", "mccnn_fst_kitti", "--model.pipeline", "kitti2015",
        "--data", "stereo_folder", "--data.root", str(tmp_path / "data"), "--data.left", "*/im0.png",
        "--data.right", "*/im1.png", "--data.max_disparity", "16", "--output_dir", str(out),
        "--trainer.accelerator", "cpu", "--trainer.enable_progress_bar", "false", "--trainer.logger", "false",
    ])  # fmt: skip
    (pfm,) = out.rglob("scene_a.pfm")  # <dataset>/scene_a.pfm
    written, valid = read_pfm(pfm)
    expected, mask = disparity(
        scene / "im0.png", scene / "im1.png", "mccnn_fst_kitti", "kitti2015", 16, device="cpu", return_mask=True
    )
    assert valid.all()  # dense: every pixel has a value
    np.testing.assert_array_equal(written, expected)
    np.testing.assert_array_equal(cv2.imread(str(pfm.with_name("scene_a_mask.png")), cv2.IMREAD_UNCHANGED) == 255, mask)
    assert len(list((out / "color").rglob("scene_a.png"))) == 1


def test_pretrained_sets_net_and_preset():
    argv = ["predict", "--config", "x.yaml", "--model.pretrained", "mccnn_fst_mb", "--data", "synthetic"]
    assert expand_pretrained(argv) == [
        "predict", "--config", "x.yaml", "--model.pretrained", "mccnn_fst_mb", "--model.net", "mccnn_fst_skip",
        "--model.preset", "middlebury", "--data", "synthetic",
    ]  # fmt: skip
    assert expand_pretrained(["fit", "--model.pretrained=mccnn_fst_kitti_9x9"])[-2:] == ["--model.preset", "kitti"]
    explicit = ["predict", "--model.net", "mccnn_fst", "--model.pretrained", "mccnn_fst_mb", "--model.preset", "kitti"]
    assert expand_pretrained(explicit) == explicit  # the user's own choice: the module then names the conflict
    assert expand_pretrained(["fit", "--model.net", "mccnn_fst", "--model.pretrained", "mccnn_fst_mb"])[-2:] == [
        "--model.preset",
        "middlebury",
    ]


def _error_line(capsys, argv, status=1) -> str:
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == status
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("ssdm: error: ")
    return err[0]


def test_untrained_network_is_refused_unless_asked(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    line = _error_line(capsys, ["predict", "--model", "mccnn_fst", *SYNTHETIC, "--output_dir", str(tmp_path / "o")])
    assert "no trained weights" in line and "--allow_untrained true" in line and "mccnn_fst_kitti" in line
    assert not (tmp_path / "o").exists()
    main(
        [
            "predict",
            "--model",
            "mccnn_fst",
            *SYNTHETIC,
            "--output_dir",
            str(tmp_path / "o"),
            "--allow_untrained",
            "true",
            "--trainer.limit_predict_batches",
            "1",
        ]
    )
    assert (tmp_path / "o" / "synthetic" / "000.pfm").is_file()


def test_skip_existing_resumes_a_prediction_cut_short(tmp_path, monkeypatch, capsys):
    # a run killed after some pairs (and between the files of one) is resumed: finished pairs are left out and
    # their files kept as they are, the others predicted; with everything written there is nothing to do
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "o"
    argv = ["predict", "--model", "ad", *SYNTHETIC, "--data.num_pairs", "3", "--output_dir", str(out)]
    main(argv)
    folder = out / "synthetic"
    assert sorted(p.name for p in folder.glob("*.pfm")) == ["000.pfm", "001.pfm", "002.pfm"]
    (folder / "001_mask.png").unlink()  # cut between two files of pair 001
    for path in folder.glob("002*"):
        path.unlink()  # cut before pair 002
    (out / "color" / "synthetic" / "002.png").unlink()
    kept = (folder / "000.pfm").stat().st_mtime_ns
    capsys.readouterr()
    main([*argv, "--skip_existing", "true"])
    printed = capsys.readouterr().out
    assert "[ssdm] 1 of 3 pairs have every output in" in printed and "left out (--skip_existing)" in printed
    assert (folder / "000.pfm").stat().st_mtime_ns == kept
    assert all((folder / name).is_file() for name in ("001_mask.png", "002.pfm", "002_mask.png"))
    with pytest.raises(SystemExit) as exit_info:
        main([*argv, "--skip_existing", "true"])
    assert exit_info.value.code == 0 and "nothing left to predict" in capsys.readouterr().out
    line = _error_line(capsys, argv)  # without either flag an existing output is refused, naming both ways on
    assert "000.pfm exists; pass --overwrite true" in line and "--skip_existing true" in line
    line = _error_line(capsys, [*argv, "--skip_existing", "true", "--overwrite", "true"])
    assert "overwrite and skip_existing exclude each other" in line


def test_layout_names_the_pair_that_cannot_fill_it(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    line = _error_line(
        capsys,
        ["predict", "--model", "ad", *SYNTHETIC, "--output_dir", str(tmp_path / "o"), "--output_layout", "kitti2015"],
    )
    assert "'synthetic/000'" in line and "NNNNNN_10" in line
    assert not (tmp_path / "o").exists()
    line = _error_line(capsys, ["predict", "--model", "ad", *SYNTHETIC, "--output_layout", "kitti"])
    assert "unknown output layout 'kitti'" in line


def test_kitti_and_middlebury_layouts(tmp_path):
    disp = torch.rand(1, 6, 9) * 50
    mask = torch.rand(1, 6, 9) > 0.5
    kitti = DisparityWriter(str(tmp_path / "k"), layout="kitti2015")
    kitti.write({"name": ["kitti2015/testing/000003_10"], "disparity": disp, "mask": mask, "seconds": 1.5})
    d, valid = read_kitti_disparity(tmp_path / "k" / "disp_0" / "000003_10.png")
    assert valid.all() and np.abs(d - disp[0].numpy()).max() <= 1 / 256
    assert (tmp_path / "k" / "mask_0" / "000003_10.png").is_file() and (
        tmp_path / "k" / "color" / "000003_10.png"
    ).is_file()
    with pytest.raises(LayoutError, match="'scene_a'"):
        kitti.check_names(["kitti2015/testing/000003_10", "scene_a"])
    mb = DisparityWriter(str(tmp_path / "m"), layout="middlebury", method="mine")
    with pytest.raises(LayoutError, match="both map to"):
        mb.check_names(["a/Piano", "b/Piano"])
    mb.write({"name": ["MiddEval3/trainingQ/Piano"], "disparity": disp, "mask": mask, "seconds": 1.5})
    folder = tmp_path / "m" / "trainingQ" / "Piano"
    d, valid = read_pfm(folder / "disp0mine.pfm")
    np.testing.assert_array_equal(d, disp[0].numpy())
    assert (folder / "timemine.txt").read_text().strip() == "1.5000"
    assert (tmp_path / "m" / "color" / "trainingQ" / "Piano.png").is_file()


def test_depth_and_point_cloud_from_predict(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "o"
    _predict_one_pair(SYNTHETIC, out, "--focal", "100", "--baseline", "0.1")
    d, _ = read_pfm(out / "synthetic" / "000.pfm")
    depth, valid = read_pfm(out / "synthetic" / "000_depth.pfm")
    mask = cv2.imread(str(out / "synthetic" / "000_mask.png"), cv2.IMREAD_UNCHANGED) == 255
    np.testing.assert_array_equal(valid, mask & (d > 0))  # invalid pixels are left out
    np.testing.assert_allclose(depth[valid], 10.0 / d[valid], rtol=1e-5)  # f B / d
    header = (out / "synthetic" / "000.ply").read_bytes().split(b"end_header")[0]
    assert f"element vertex {int(valid.sum())}".encode() in header
    line = _error_line(capsys, ["predict", "--model", "ad", *SYNTHETIC, "--calibration", str(tmp_path / "no.txt")])
    assert "calibration file" in line and "no.txt" in line and "does not exist" in line
    line = _error_line(capsys, ["predict", "--model", "ad", *SYNTHETIC, "--focal", "0", "--baseline", "0.1"])
    assert "focal must be > 0, got 0.0" in line


def test_docstring_examples_run():
    """The examples in the docstrings (disparity() on Motorcycle, shipped in scikit-image) run as doctests."""
    import doctest

    import ssdm_lightning.inference.api
    import ssdm_lightning.outputs.geometry

    for module in (ssdm_lightning.inference.api, ssdm_lightning.outputs.geometry):
        result = doctest.testmod(module)
        assert result.attempted > 0 and result.failed == 0, module.__name__


# -- large images: bands of rows and the memory check ---------------------------------------------------
@pytest.fixture(autouse=True)
def _heap_returns_freed_memory(monkeypatch):
    """The memory estimates as without `ssdm`'s retained heap (an in-process `main` turns it on for good)."""
    monkeypatch.setattr("ssdm_lightning.system.hardware.freed_memory_retained", lambda: False)


def test_a_retained_heap_raises_the_estimate(monkeypatch):
    from ssdm_lightning.inference import NotEnoughMemoryError, check_memory

    config = PipelineConfig.preset("middlebury")
    needed = 3.25 * 100 * 200 * 65 * 4
    check_memory(1, 100, 200, 64, config, torch.device("cpu"), available=int(needed) + 1)
    monkeypatch.setattr("ssdm_lightning.system.hardware.freed_memory_retained", lambda: True)
    with pytest.raises(NotEnoughMemoryError, match=r"\(4.23x its similarity volume\)"):
        check_memory(1, 100, 200, 64, config, torch.device("cpu"), available=int(needed) + 1)


def test_bands_of_rows_give_the_whole_images_winner_take_all(synthetic):
    pair, left, right = synthetic
    metric = zoo.pretrained("mccnn_fst_mb")
    whole = predict_pair(metric, left, right, 16, None, PredictOptions(dense=False), "cosine01", keep_volume=True)
    for rows in (1, 5, 47, 48, 100):  # one row, several bands, a last band of one row, the whole, more
        bands = predict_pair(
            metric, left, right, 16, None, PredictOptions(dense=False, band_rows=rows), "cosine01", keep_volume=True
        )
        assert torch.equal(bands.disparity, whole.disparity) and torch.equal(bands.mask, whole.mask), rows
        torch.testing.assert_close(bands.cost_volume, whole.cost_volume, rtol=0, atol=1e-6)
    # the fills search along 16 directions: the band's margin holds them here too
    dense = predict_pair(metric, left, right, 16, None, PredictOptions(), "cosine01")
    dense_bands = predict_pair(metric, left, right, 16, None, PredictOptions(band_rows=8), "cosine01")
    assert torch.equal(dense_bands.disparity, dense.disparity)


def test_bands_of_rows_with_a_pipeline_stay_close_to_the_whole_image(synthetic):
    pair, left, right = synthetic
    metric = zoo.pretrained("mccnn_fst_mb")
    config = PipelineConfig.preset("middlebury", asw=True, shift_radius=5)
    whole = predict_pair(metric, left, right, 16, config, PredictOptions(), "cosine01")
    bands = predict_pair(metric, left, right, 16, config, PredictOptions(band_rows=10), "cosine01")
    assert bands.disparity.shape == whole.disparity.shape and torch.isfinite(bands.disparity).all()
    # the margin (5 + 5 + 8 + 64 rows) exceeds this image: every band sees all of it, as the whole does
    assert (bands.disparity - whole.disparity).abs().max() < 0.5


@pytest.mark.parametrize("rows", [0, -3, True, 2.5, "10"])
def test_band_rows_must_be_a_positive_int(rows):
    with pytest.raises(ValueError, match="band_rows must be an int >= 1"):
        PredictOptions(band_rows=rows)


def test_memory_check_refuses_and_names_a_band_that_fits(monkeypatch):
    import re

    from ssdm_lightning.inference import NotEnoughMemoryError, check_memory, peak_volume_factor

    monkeypatch.delenv("SSDM_MEMORY_LIMIT", raising=False)
    config = PipelineConfig.preset("middlebury")
    volume = 2000 * 2964 * 281 * 4  # full-size Middlebury 2014 at D 280: 6.7 GB
    needed = peak_volume_factor(config) * volume
    check_memory(1, 2000, 2964, 280, config, torch.device("cpu"), available=int(needed) + 1)  # fits: nothing
    with pytest.raises(NotEnoughMemoryError) as info:
        check_memory(1, 2000, 2964, 280, config, torch.device("cpu"), margin=69, available=8 * 2**30)
    message = str(info.value)
    assert "2000x2964 image at max_disparity 280 needs about 20.2 GiB on cpu (3.25x" in message
    assert "8.0 GiB is free" in message
    rows = int(re.search(r"band_rows (\d+)", message).group(1))
    assert 100 < rows < 2000
    check_memory(1, 2000, 2964, 280, config, torch.device("cpu"), rows, 69, available=8 * 2**30)  # it fits
    # the whole volume kept beside the bands (save_cost_volume): 6.2 GiB more, and a smaller band suggested
    with pytest.raises(NotEnoughMemoryError) as info:
        check_memory(1, 2000, 2964, 280, config, torch.device("cpu"), rows, 69, available=8 * 2**30, keep_volume=True)
    assert int(re.search(r"band_rows (\d+)", str(info.value)).group(1)) < rows // 3
    with pytest.raises(NotEnoughMemoryError, match="not even one band row fits"):
        check_memory(1, 2000, 2964, 280, config, torch.device("cpu"), margin=69, available=2**20)
    assert (
        peak_volume_factor(None)
        < peak_volume_factor(config)
        < peak_volume_factor(PipelineConfig.preset("middlebury", asw=True, shift_radius=5))
    )


@pytest.mark.parametrize(
    "value, expected",
    [("8G", 8 * 2**30), ("512M", 512 * 2**20), ("1.5GiB", 3 * 2**29), ("2048", 2048), (" 3 gb ", 3 * 2**30)],
)
def test_memory_limit_reads_sizes(monkeypatch, value, expected):
    from ssdm_lightning.inference import available_memory, memory_limit

    monkeypatch.setenv("SSDM_MEMORY_LIMIT", value)
    assert memory_limit() == expected
    assert available_memory(torch.device("cpu")) <= expected


@pytest.mark.parametrize("value", ["lots", "-1G", "0", "8X"])
def test_memory_limit_refuses_what_is_not_a_size(monkeypatch, value):
    from ssdm_lightning.inference import MemoryLimitError, memory_limit

    monkeypatch.setenv("SSDM_MEMORY_LIMIT", value)
    with pytest.raises(MemoryLimitError, match="SSDM_MEMORY_LIMIT=.* is not a size"):
        memory_limit()


def test_predict_and_test_refuse_a_pair_that_does_not_fit_in_one_line(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("SSDM_MEMORY_LIMIT", "2M")
    tall = [*SYNTHETIC, "--data.height", "400"]  # 3.1 MiB of volume for the WTA; bands need 36 rows each side
    out = tmp_path / "o"
    line = _error_line(capsys, ["predict", "--model", "ad", *tall, "--output_dir", str(out)])
    assert "pair synthetic/000: a 400x96 image at max_disparity 16 needs about 3.1 MiB on cpu (1.25x" in line
    assert "and 2.0 MiB is allowed (SSDM_MEMORY_LIMIT)" in line
    rows = int(line.partition("band_rows ")[2].split()[0])
    assert 100 < rows < 400
    assert not out.exists()  # nothing written before the refusal
    _predict_one_pair(tall, out, "--band_rows", str(rows))
    assert (out / "synthetic" / "000.pfm").is_file()
    line = _error_line(capsys, ["test", "--model", "ad", *tall, "--model.pipeline", "kitti2015"])  # whole maps
    assert "pair synthetic/000" in line and "`ssdm predict --band_rows N`" in line
    monkeypatch.setenv("SSDM_MEMORY_LIMIT", "lots")
    line = _error_line(capsys, ["predict", "--model", "ad", *SYNTHETIC, "--output_dir", str(out / "x")])
    assert "SSDM_MEMORY_LIMIT='lots' is not a size" in line


def test_running_out_of_accelerator_memory_is_the_same_refusal(synthetic, monkeypatch):
    from ssdm_lightning.inference import NotEnoughMemoryError
    from ssdm_lightning.inference import pair as inference  # the module whose calls are patched

    pair, left, right = synthetic
    metric = zoo.get_model("ad")

    def out_of_memory(*args):
        raise torch.OutOfMemoryError("CUDA out of memory. Tried to allocate 6.20 GiB")

    monkeypatch.setattr(metric, "cost_volume", out_of_memory)
    monkeypatch.setattr(inference, "available_memory", lambda device: 1_000_000)  # the estimate fits
    real_check = inference.check_memory
    calls = []
    monkeypatch.setattr(inference, "check_memory", lambda *a, **k: calls.append(k) or real_check(*a, **k))
    with pytest.raises(NotEnoughMemoryError, match=r"ran out of cpu memory: a 48x96 image .* 977 KiB is free"):
        predict_pair(metric, left, right, 16, None, PredictOptions(), "negate")
    assert len(calls) == 2  # before the work (it fitted), then after the allocator's refusal


def test_evaluation_bands_a_volume_that_does_not_fit_and_gives_the_same_maps(synthetic, monkeypatch):
    from ssdm_lightning.evaluation.metrics import right_wta_disparity, wta_disparity
    from ssdm_lightning.inference import NotEnoughMemoryError
    from ssdm_lightning.inference import pair as inference  # the module whose calls are patched

    pair, left, right = synthetic
    metric = zoo.pretrained("mccnn_fst_mb")
    volume = metric.cost_volume(left, right, 16)
    calls = []
    real = metric.cost_volume
    monkeypatch.setattr(
        metric, "cost_volume", lambda left, right, d: calls.append(left.shape[2]) or real(left, right, d)
    )
    whole = inference.wta_disparities(metric, left, right, 16)
    assert calls == [48]
    torch.testing.assert_close(whole[0], wta_disparity(volume), rtol=0, atol=0)
    torch.testing.assert_close(whole[1], right_wta_disparity(volume), rtol=0, atol=0)
    row = 1.25 * 96 * 17 * 4
    for free, rows in ((30 * row, 14), (11.5 * row, 1)):  # 0.8 of 30 rows less 2 x 5 of margin: 14 rows
        calls.clear()
        monkeypatch.setattr(inference, "available_memory", lambda device, f=free: int(f))
        banded = inference.wta_disparities(metric, left, right, 16)
        assert max(calls) <= rows + 10 and len(calls) >= 48 // (rows + 1)
        assert torch.equal(banded[0], whole[0]) and torch.equal(banded[1], whole[1])
    monkeypatch.setattr(inference, "available_memory", lambda device: int(10 * row))  # 1 + 2 x 5 rows: too many
    with pytest.raises(NotEnoughMemoryError, match="not even one band row fits"):
        inference.wta_disparities(metric, left, right, 16)


def test_ssdm_test_without_a_pipeline_evaluates_a_large_pair_in_bands(tmp_path, monkeypatch, capsys):
    import json

    monkeypatch.chdir(tmp_path)
    tall = [*SYNTHETIC, "--data.height", "400", "--model.pipeline", "null", "--trainer.limit_test_batches", "1"]
    rows = {}
    for limit in ("", "2M"):  # the whole volume (3.1 MiB), then bands
        monkeypatch.setenv("SSDM_MEMORY_LIMIT", limit)
        main(
            [
                "test",
                "--model",
                "ad",
                *tall,
                "--trainer.default_root_dir",
                str(tmp_path / f"run{limit}"),
                "--trainer.logger",
                "true",
            ]
        )
        (table,) = (tmp_path / f"run{limit}").rglob("test_results.json")
        rows[limit] = json.loads(table.read_text())
    assert rows[""] == rows["2M"]


def test_predict_checks_every_pairs_memory_before_the_first_map(tmp_path, monkeypatch, capsys):
    rng = np.random.default_rng(0)
    for name, height in (("a_small", 40), ("b_large", 400)):  # the small one is first: nothing may be written
        scene = tmp_path / "data" / name
        scene.mkdir(parents=True)
        image = rng.integers(0, 255, (height, 96), dtype=np.uint8)
        _gray_png(scene / "im0.png", image)
        _gray_png(scene / "im1.png", np.roll(image, -4, axis=1))
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("SSDM_MEMORY_LIMIT", "2M")  # a_small needs 0.3 MiB, b_large 3.1 MiB
    out = tmp_path / "out"
    argv = ["predict", "--model", "ad", "--data", "stereo_folder", "--data.root", str(tmp_path / "data"),
            "--data.left", "*/im0.png", "--data.right", "*/im1.png", "--data.max_disparity", "16",
            "--output_dir", str(out), "--trainer.accelerator", "cpu", "--trainer.enable_progress_bar", "false",
            "--trainer.logger", "false"]  # fmt: skip
    line = _error_line(capsys, argv)
    assert (
        line.startswith("ssdm: error: pair stereo_folder/b_large: a 400x96 image at max_disparity 16")
        and "band_rows" in line
    )
    assert not out.exists()


def test_an_output_folder_inside_the_dataset_is_one_line_before_any_work(tmp_path, monkeypatch, capsys):
    scene = tmp_path / "data" / "scene_a"
    scene.mkdir(parents=True)
    image = np.random.default_rng(1).integers(0, 255, (40, 96), dtype=np.uint8)
    _gray_png(scene / "im0.png", image)
    _gray_png(scene / "im1.png", np.roll(image, -4, axis=1))
    monkeypatch.chdir(tmp_path)
    line = _error_line(capsys, [
        "predict", "--model", "ad", "--data", "stereo_folder", "--data.root", str(tmp_path / "data"),
        "--data.left", "*/im0.png", "--data.right", "*/im1.png", "--data.max_disparity", "16",
        "--output_dir", str(tmp_path / "data" / "out"), "--trainer.accelerator", "cpu",
        "--trainer.enable_progress_bar", "false", "--trainer.logger", "false",
    ])  # fmt: skip
    assert "is inside the dataset folder" in line and str(tmp_path / "data") in line
    assert not (tmp_path / "data" / "out").exists()


@pytest.mark.parametrize("height, band, margin", [(48, 10, 3), (48, 1, 0), (48, 47, 5), (7, 3, 10), (100, 33, 16)])
def test_band_windows_cover_every_row_once_with_its_margin_and_one_shape(height, band, margin):
    from ssdm_lightning.inference import band_windows

    windows = band_windows(height, band, margin)
    kept = [row for r0, r1, _, _ in windows for row in range(r0, r1)]
    assert kept == list(range(height))
    assert len({hi - lo for _, _, lo, hi in windows}) == 1  # one shape for every band
    for r0, r1, lo, hi in windows:
        assert 0 <= lo <= r0 < r1 <= hi <= height and r1 - r0 <= band
        assert r0 - lo >= min(margin, r0) and hi - r1 >= min(margin, height - r1)


def test_test_scores_the_map_that_predict_writes_without_fills(synthetic):
    # one path: validation's and `ssdm test`'s pipeline map is predict's dense=False map, and a pipeline's own
    # left-right threshold holds in both (predict no longer puts MC-CNN's 1.1 over it)
    from ssdm_lightning.inference import evaluation_disparities

    _, left, right = synthetic
    metric = zoo.get_model("ad")
    config = PipelineConfig.preset("middlebury", similarity="negate")
    config = type(config)(**{**config.__dict__, "lr_check": True, "lr_threshold": 3.5})
    scored = evaluation_disparities(metric, left, right, 16, config)
    written = predict_pair(metric, left, right, 16, config, PredictOptions(dense=False), "negate")
    volume = metric.cost_volume(left, right, 16)
    torch.testing.assert_close(scored["pipeline"], written.disparity, rtol=0, atol=0)
    torch.testing.assert_close(written.disparity, run_pipeline(volume, None, left, right, config), rtol=0, atol=0)
    strict = predict_pair(metric, left, right, 16, config, PredictOptions(dense=False, lr_threshold=1.1), "negate")
    assert not torch.equal(strict.disparity, written.disparity)  # the threshold is the config's, not 1.1
    assert torch.equal(scored["wta"], volume.argmax(1).float())


def test_test_keeps_its_volume_in_the_workspace_and_scores_the_same(synthetic):
    """``ssdm test``'s loop gives one workspace to every pair: the volume goes into its buffer, the same maps."""
    from ssdm_lightning.inference import evaluation_disparities
    from ssdm_lightning.pipeline import PipelineWorkspace

    _, left, right = synthetic
    metric = zoo.get_model("mccnn_fst").eval()
    config = PipelineConfig.preset("middlebury")
    alone = evaluation_disparities(metric, left, right, 16, config)
    workspace = PipelineWorkspace()
    for _ in range(2):
        kept = evaluation_disparities(metric, left, right, 16, config, workspace)
        for name, value in alone.items():
            assert torch.equal(kept[name], value), name
    assert "similarity" in workspace._buffers
    workspace.clear()


def test_the_module_predicts_with_the_options_it_is_given(synthetic):
    from ssdm_lightning.training.module import SSDMModule

    pair, left, right = synthetic
    model = SSDMModule(net="ad", pipeline="middlebury")
    batch = {"left": left, "right": right, "max_disparity": torch.tensor([16]), "name": ["p"]}
    with pytest.raises(TypeError, match="PredictOptions"):
        model.configure_prediction({"dense": False})
    model.configure_prediction(PredictOptions(dense=False), keep_cost_volume=True)
    out = model.predict_step(batch, 0)
    assert out["cost_volume"].shape == (1, 17, *left.shape[2:])
    torch.testing.assert_close(out["disparity"], model._disparities(batch, with_pipeline=True)["pipeline"])
    model.configure_prediction(PredictOptions(dense=True))
    assert model.hparams.keep_cost_volume  # None keeps what was asked before
    assert not torch.equal(model.predict_step(batch, 0)["disparity"], out["disparity"])
