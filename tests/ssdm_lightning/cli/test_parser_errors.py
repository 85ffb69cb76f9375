"""Bad inputs a user gives: each is one line ``ssdm: error: ...`` naming the file or value, exit status 1 (2
for an argument the parser refuses), no traceback, and, where the headers or the arguments tell, no run folder.

``BAD_INPUTS`` is the list docs/reliability.md counts.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from datamodules import DataError, read_disparity_pfm, write_pfm
from ssdm_lightning.cli.command import _user_error, main


def _folder(root: Path, fake_module) -> Path:
    fake_module.make_folder(root, np.random.default_rng(0))
    return root


def _truncate(path: Path, keep: float = 0.5) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


def _garble_png_data(path: Path) -> None:
    """Signature, IHDR and IEND intact, the compressed pixels replaced by noise: only decoding finds it."""
    data = bytearray(path.read_bytes())
    start, end = 33, len(data) - 12  # after IHDR, before IEND
    data[start + 8 : end - 4] = np.random.default_rng(0).integers(0, 256, end - 4 - start - 8, dtype=np.uint8).tobytes()
    path.write_bytes(bytes(data))


def _crafted_pickle(path: Path) -> Path:
    class Payload:
        def __reduce__(self):
            return (os.system, (f"touch {path.parent / 'pwned'}",))

    torch.save({"state_dict": {}, "hyper_parameters": {}, "payload": Payload()}, path)  # what a .ckpt looks like
    return path


# (id, make(tmp, fake_module) -> argv, exit status, words the line must hold, refused before the run folder)

# one step of one batch of 2 single lines on the CPU, no progress bar: on a stereo folder and on the synthetic lines
# (the fake pairs are too small for the default blocks of 4 lines)
ONE_STEP = [
    "--data.lines_per_batch",
    "2",
    "--data.block_height",
    "1",
    "--data.pairs_per_batch",
    "1",
    "--data.batches_per_epoch",
    "1",
    "--trainer.max_steps",
    "1",
    "--trainer.accelerator",
    "cpu",
    "--trainer.enable_progress_bar",
    "false",
]
FOLDER = ["--data", "stereo_folder", "--data.max_disparity", "8", *ONE_STEP, "--trainer.enable_model_summary", "false"]
SYN = ["--data", "synthetic", *ONE_STEP]


def folder_case(change, *extra: str):
    def make(tmp: Path, fake_module) -> list[str]:
        root = _folder(tmp / "pairs", fake_module)
        change(root)
        return ["fit", *FOLDER, "--data.root", str(root), "--data.disparity", "*/disp0.pfm", *extra]

    return make


def args_case(*argv: str):
    return lambda tmp, fake_module: list(argv)


def _resize(path: Path, height: int, width: int) -> None:
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(path), cv2.resize(image, (width, height), interpolation=cv2.INTER_NEAREST))


def _small(root: Path) -> None:
    for name in ("scene_a", "scene_b"):
        for view in ("im0.png", "im1.png"):
            _resize(root / name / view, 12, 64)
        write_pfm(root / name / "disp0.pfm", np.ones((12, 64), np.float32))


def _kitti_8bit(tmp: Path, fake_module) -> list[str]:
    root = tmp / "kitti2015"
    fake_module.make_kitti2015(root, np.random.default_rng(0))
    gt = root / "training" / "disp_occ_0" / "000001_10.png"
    cv2.imwrite(str(gt), (cv2.imread(str(gt), cv2.IMREAD_UNCHANGED) // 256).astype(np.uint8))
    return ["fit", "--data", "kitti2015", "--data.root", str(root), *FOLDER[2:]]


def _float_tiff_with_nan(tmp: Path, fake_module) -> list[str]:
    # float TIFFs as a camera pipeline writes them, one NaN pixel: normalising it made the whole image NaN
    root = _folder(tmp / "pairs", fake_module)
    for png in root.glob("*/im[01].png"):
        image = cv2.imread(str(png), cv2.IMREAD_UNCHANGED).astype(np.float32) / 255.0
        if png.parent.name == "scene_a" and png.name == "im0.png":
            image[3, 4] = np.nan
        cv2.imwrite(str(png.with_suffix(".tiff")), image)
    return ["fit", *FOLDER, "--data.root", str(root), "--data.left", "*/im0.tiff", "--data.right", "*/im1.tiff"]


def _pfm_images_with_nan(block: slice):
    # float PFM views (a renderer's output) with NaN pixels: read_pfm's "unknown" became 0 and was matched
    def make(tmp: Path, fake_module) -> list[str]:
        root = _folder(tmp / "pairs", fake_module)
        for png in root.glob("*/im[01].png"):
            image = cv2.imread(str(png), cv2.IMREAD_GRAYSCALE).astype(np.float32)
            if png.parent.name == "scene_a" and png.name == "im0.png":
                image[block, block] = np.nan
            write_pfm(png.with_suffix(".pfm"), image)
        return ["fit", *FOLDER, "--data.root", str(root), "--data.left", "*/im0.pfm", "--data.right", "*/im1.pfm"]

    return make


def _predict_smaller_than_receptive_field(tmp: Path, fake_module) -> list[str]:
    root = _folder(tmp / "pairs", fake_module)
    for png in root.glob("*/im[01].png"):
        _resize(png, 5, 40)
    return [
        "predict",
        "--model.pretrained",
        "mccnn_fst_mb",
        "--data",
        "stereo_folder",
        "--data.root",
        str(root),
        "--data.max_disparity",
        "8",
        "--trainer.accelerator",
        "cpu",
        "--trainer.logger",
        "false",
        "--output_dir",
        str(tmp / "out"),
    ]


def _predict_with_calibration(name: str, text: str | None):
    def make(tmp: Path, fake_module) -> list[str]:
        path = tmp / name
        path.mkdir() if text is None else path.write_text(text)
        return [
            "predict",
            "--model",
            "ad",
            *SYN,
            "--trainer.logger",
            "false",
            "--output_dir",
            str(tmp / "out"),
            "--calibration",
            str(path),
        ]

    return make


OAKD = {"fx": 451.0, "baseline_meters": 0.075, "cx0": 299.0, "cx1": 299.0, "cy": 240.0}


PREDICT_FOLDER = [
    "predict",
    "--model",
    "ad",
    "--data",
    "stereo_folder",
    "--data.max_disparity",
    "8",
    "--trainer.accelerator",
    "cpu",
    "--trainer.logger",
    "false",
]


def _output_among_inputs_outside_the_root(tmp: Path, fake_module) -> list[str]:
    # the guard looked at the root only: a pattern reaching out of it wrote predictions among the images
    _folder(tmp / "victim", fake_module)
    (tmp / "decoy").mkdir()
    return [
        *PREDICT_FOLDER,
        "--data.root",
        str(tmp / "decoy"),
        "--data.left",
        "../victim/*/im0.png",
        "--data.right",
        "../victim/*/im1.png",
        "--output_dir",
        str(tmp / "victim" / "scene_a"),
    ]


def _absolute_pattern(tmp: Path, fake_module) -> list[str]:
    root = _folder(tmp / "pairs", fake_module)
    return ["fit", *FOLDER, "--data.root", str(root), "--data.left", f"{root}/*/im0.png"]


def _dotdot_name_with_skip_existing(tmp: Path, fake_module) -> list[str]:
    root = _folder(tmp / "pairs", fake_module)
    for view in ("im0", "im1"):
        (root / "scene_b" / f"{view}.png").rename(root / f"..\\b_{view}.png")
        (root / "scene_a" / f"{view}.png").rename(root / f"a_{view}.png")
    return [
        *PREDICT_FOLDER,
        "--data.root",
        str(root),
        "--data.left",
        "*_im0.png",
        "--data.right",
        "*_im1.png",
        "--output_dir",
        str(tmp / "out"),
        "--skip_existing",
        "true",
    ]


def _pipeline_yaml(text: str):
    def make(tmp: Path, fake_module) -> list[str]:
        (tmp / "pipe.yaml").write_text(text)
        return ["test", "--model", "ad", *SYN, "--trainer.logger", "false", "--model.pipeline", str(tmp / "pipe.yaml")]

    return make


def _config_file(text: str):
    def make(tmp: Path, fake_module) -> list[str]:
        (tmp / "c.yaml").write_text(text)
        return ["fit", "--config", str(tmp / "c.yaml")]

    return make


def _gt_8_bit_png_read_as_16(root: Path) -> None:
    for png in root.glob("*/disp0.png"):  # the true disparities (2-7 px) as 8-bit values, read at 256 per px
        cv2.imwrite(str(png), np.round(cv2.imread(str(png), cv2.IMREAD_UNCHANGED) / 256.0).astype(np.uint8))


def _gt_pfm_1000x(root: Path) -> None:
    for pfm in root.glob("*/disp0.pfm"):
        values, valid = read_disparity_pfm(pfm)
        write_pfm(pfm, values * 1000, valid)


def _jpeg_with_corrupt_data(tmp: Path, fake_module) -> list[str]:
    # scan data garbled, the end marker intact: libjpeg's "Corrupt JPEG data" went by and a map was made
    root = _folder(tmp / "pairs", fake_module)
    for png in root.glob("*/im[01].png"):
        cv2.imwrite(str(png.with_suffix(".jpg")), cv2.imread(str(png)))
    path = root / "scene_a" / "im0.jpg"
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle : middle + 200] = np.random.default_rng(1).integers(0, 256, 200, dtype=np.uint8).tobytes()
    path.write_bytes(bytes(data))
    return ["fit", *FOLDER, "--data.root", str(root), "--data.left", "*/im0.jpg", "--data.right", "*/im1.jpg"]


def _preset_dict_checkpoint(path: Path) -> None:  # was "unhashable type: 'dict'"
    from ssdm_lightning.training.module import SSDMModule

    module = SSDMModule(net="mccnn_fst")
    torch.save({"state_dict": module.state_dict(), "hyper_parameters": {**module.hparams, "preset": {"a": 1}}}, path)


def _checkpoint_case(content):
    def make(tmp: Path, fake_module) -> list[str]:
        path = tmp / "model.ckpt"
        content(path)
        return ["test", *SYN, "--ckpt_path", str(path), "--trainer.logger", "false"]

    return make


def _truncated_checkpoint(path: Path) -> None:
    torch.save({"state_dict": {"w": torch.zeros(1000)}, "hyper_parameters": {}}, path)
    _truncate(path, 0.6)


def _predict_existing(tmp: Path, fake_module) -> list[str]:
    out = tmp / "out"
    (out / "synthetic").mkdir(parents=True)
    (out / "synthetic" / "001.pfm").write_bytes(b"earlier result")
    return ["predict", "--model", "ad", *SYN, "--output_dir", str(out)]


def _predict_into_file(tmp: Path, fake_module) -> list[str]:
    (tmp / "out.txt").write_text("a file")
    return ["predict", "--model", "ad", *SYN, "--output_dir", str(tmp / "out.txt")]


def _newest_run_other_net(tmp: Path, fake_module) -> list[str]:
    from ssdm_lightning.training.module import SSDMModule

    folder = tmp / "runs" / "ssdm" / "version_0" / "checkpoints"
    folder.mkdir(parents=True)
    module = SSDMModule(net="l2_embedding")
    torch.save({"state_dict": module.state_dict(), "hyper_parameters": dict(module.hparams)}, folder / "last.ckpt")
    return ["test", *SYN, "--ckpt_path", "last"]


BAD_INPUTS = [
    (
        "truncated-left-png",
        folder_case(lambda r: _truncate(r / "scene_a" / "im0.png")),
        1,
        ["scene_a/im0.png", "truncated PNG"],
        True,
    ),
    (
        "garbage-png",
        folder_case(lambda r: (r / "scene_b" / "im1.png").write_bytes(os.urandom(300))),
        1,
        ["scene_b/im1.png", "not a PNG"],
        True,
    ),
    (
        "empty-png",
        folder_case(lambda r: (r / "scene_a" / "im1.png").write_bytes(b"")),
        1,
        ["scene_a/im1.png", "empty file"],
        True,
    ),
    (
        "png-garbage-pixels",
        folder_case(lambda r: _garble_png_data(r / "scene_a" / "im0.png")),
        1,
        ["scene_a/im0.png", "cannot decode"],
        False,
    ),
    (
        "left-right-size",
        folder_case(lambda r: _resize(r / "scene_a" / "im1.png", 40, 70)),
        1,
        ["scene_a", "differ in size"],
        True,
    ),
    (
        "gt-size",
        folder_case(lambda r: write_pfm(r / "scene_b" / "disp0.pfm", np.ones((5, 6), np.float32))),
        1,
        ["disp0.pfm", "6x5"],
        True,
    ),
    (
        "pfm-bad-header",
        folder_case(lambda r: (r / "scene_a" / "disp0.pfm").write_bytes(b"PX\n3 2\n-1\n" + bytes(24))),
        1,
        ["disp0.pfm", "not a PFM"],
        True,
    ),
    (
        "pfm-truncated",
        folder_case(lambda r: _truncate(r / "scene_a" / "disp0.pfm")),
        1,
        ["disp0.pfm", "truncated PFM"],
        True,
    ),
    (
        "pfm-zero-scale",
        folder_case(lambda r: (r / "scene_a" / "disp0.pfm").write_bytes(b"Pf\n3 2\n0\n" + bytes(24))),
        1,
        ["disp0.pfm", "non-zero"],
        True,
    ),
    ("missing-right", folder_case(lambda r: (r / "scene_b" / "im1.png").unlink()), 1, ["im1.png"], True),
    ("smaller-than-receptive-field", folder_case(_small), 1, ["height 12", "too small"], True),
    (
        "png-gt-without-scale",
        folder_case(lambda r: None, "--data.disparity", "*/disp0.png"),
        1,
        ["disparity_scale"],
        True,
    ),
    ("max-disparity-0", args_case("fit", *SYN, "--data.max_disparity", "0"), 1, ["max_disparity", "got 0"], True),
    (
        "max-disparity-negative",
        folder_case(lambda r: None, "--data.max_disparity", "-4"),
        1,
        ["max_disparity", "-4"],
        True,
    ),
    (
        "max-disparity-too-wide",
        folder_case(lambda r: None, "--data.max_disparity", "5000"),
        1,
        ["max_disparity 5000"],
        True,
    ),
    ("lines-per-batch-0", args_case("fit", *SYN, "--data.lines_per_batch", "0"), 1, ["lines_per_batch", "got 0"], True),
    ("batches-per-epoch-0", args_case("fit", *SYN, "--data.batches_per_epoch", "0"), 1, ["batches_per_epoch"], True),
    ("block-height-0", args_case("fit", *SYN, "--data.block_height", "0"), 1, ["block_height"], True),
    (
        "float-tiff-with-nan",
        _float_tiff_with_nan,
        1,
        ["scene_a/im0.tiff", "1 of", "NaN or infinite", "row 3, column 4"],
        False,
    ),
    (
        "pfm-image-nan-block",
        _pfm_images_with_nan(slice(2, 12)),
        1,
        ["scene_a/im0.pfm", "100 of", "NaN or infinite", "row 2, column 2"],
        False,
    ),
    (
        "pfm-image-all-nan",
        _pfm_images_with_nan(slice(None)),
        1,
        ["scene_a/im0.pfm", "NaN or infinite", "row 0, column 0"],
        False,
    ),
    (
        "gt-8-bit-png-at-scale-256",
        folder_case(_gt_8_bit_png_read_as_16, "--data.disparity", "*/disp0.png", "--data.disparity_scale", "256"),
        1,
        ["disp0.png", "no better than disparity 0", "disparity_scale"],
        False,
    ),
    (
        "gt-pfm-1000x",
        folder_case(_gt_pfm_1000x),
        1,
        ["disp0.pfm", "disparities up to", "wide image", "wrong scale"],
        False,
    ),
    ("jpeg-corrupt-data-intact-end", _jpeg_with_corrupt_data, 1, ["scene_a/im0.jpg", "corrupt JPEG data"], False),
    ("kitti-gt-8-bit", _kitti_8bit, 1, ["000001_10.png", "8-bit", "16-bit"], True),
    (
        "strategy-mill",
        args_case("fit", *SYN, "--model.strategy", "mill"),
        1,
        ["'mill'", "contrastive_dp", "mil_contrastive"],
        True,
    ),
    ("strategy-short-mill", args_case("fit", "--strategy", "mill"), 2, ["'mill'", "contrastive_dp"], True),
    (
        "strategy-extra-argument",
        args_case("fit", *SYN, "--strategy", "mil", "--model.strategy.occlusion_length", "5"),
        2,
        ["--model.strategy.occlusion_length", "not an argument of MIL", "valid: margin"],
        True,
    ),
    (
        "strategy-argument-of-the-model",
        args_case("fit", *SYN, "--model.margin", "0.3"),
        2,
        ["--model.margin", "--model.strategy.margin"],
        True,
    ),
    (
        "strategy-margin-negative",
        args_case("fit", *SYN, "--strategy", "mil", "--model.strategy.margin", "-1"),
        1,
        ["model.strategy", "margin", "-1"],
        True,
    ),
    (
        "strategy-unknown-backend",
        args_case("fit", *SYN, "--strategy", "contrastive_dp", "--model.strategy.backend", "gpu"),
        1,
        ["model.strategy", "'gpu'", "numba"],
        True,
    ),
    (
        "net-extra-argument",
        args_case("fit", *SYN, "--model.net", "MCCNNFst", "--model.net.window", "5"),
        2,
        ["--model.net.window", "not an argument of MCCNNFst", "valid: preset, features, num_layers"],
        True,
    ),
    (
        "net-argument-refused",
        args_case("fit", *SYN, "--model.net", "MCCNNFst", "--model.net.pool_radius", "-1"),
        1,
        ["MCCNNFst: pool_radius must be an int >= 0", "got -1"],
        True,
    ),
    (
        "net-skip-layer-refused",
        args_case("test", *SYN, "--model.net", "zoo.MCCNNFstSkip", "--model.net.skip_layer", "9"),
        1,
        ["MCCNNFstSkip: skip_layer must be an int in [1, 3]", "got 9"],
        True,
    ),
    (
        "net-setting-of-a-name",
        args_case("test", *SYN, "--model.pretrained", "mccnn_fst_mb", "--model.net.guide_gamma", "1.0"),
        2,
        [
            "--model.net.guide_gamma: --model.net is the name 'mccnn_fst_skip'",
            "--model.net zoo.MCCNNFstSkip --model.net.preset PRESET --model.net.guide_gamma 1.0",
        ],
        True,
    ),
    (
        "net-preset-other-than-model",
        args_case("fit", *SYN, "--model.net", "MCCNNFst", "--model.net.preset", "middlebury"),
        1,
        ["preset 'middlebury'", "model.preset is 'kitti'", "--model.preset middlebury"],
        True,
    ),
    ("negative-lr", args_case("fit", *SYN, "--model.lr", "-0.1"), 1, ["model.lr", "-0.1"], True),
    ("zero-lr", args_case("fit", *SYN, "--model.lr", "0"), 1, ["model.lr", "got 0"], True),
    ("unknown-net", args_case("fit", *SYN, "--model.net", "resnet"), 1, ["'resnet'", "mccnn_fst"], True),
    ("unknown-preset", args_case("fit", *SYN, "--model.preset", "eth3d"), 1, ["'eth3d'"], True),
    ("unknown-pipeline", args_case("fit", *SYN, "--model.pipeline", "kitti2099"), 1, ["kitti2099", "kitti2015"], True),
    ("unknown-pretrained", args_case("fit", *SYN, "--model.pretrained", "mccnn_nope"), 1, ["mccnn_nope"], True),
    ("output-format", args_case("predict", *SYN, "--output_format", "png"), 2, ["'png'", "kitti_png", "pfm"], True),
    (
        "garbage-checkpoint",
        _checkpoint_case(lambda p: p.write_bytes(os.urandom(2000))),
        1,
        ["model.ckpt", "not readable"],
        True,
    ),
    ("truncated-checkpoint", _checkpoint_case(_truncated_checkpoint), 1, ["model.ckpt", "truncated or corrupt"], True),
    ("empty-checkpoint", _checkpoint_case(lambda p: p.write_bytes(b"")), 1, ["model.ckpt", "empty"], True),
    ("crafted-pickle-checkpoint", _checkpoint_case(_crafted_pickle), 1, ["model.ckpt", "refused"], True),
    (
        "missing-checkpoint",
        args_case("test", *SYN, "--ckpt_path", "nothing.ckpt"),
        2,
        ["nothing.ckpt", "does not exist"],
        True,
    ),
    ("last-of-another-net", _newest_run_other_net, 1, ["net='l2_embedding'", "pass its path"], True),
    (
        "predict-smaller-than-receptive-field",
        _predict_smaller_than_receptive_field,
        1,
        ["40x5", "smaller than the receptive field 11x11"],
        True,
    ),
    (
        "calibration-empty-baseline",
        _predict_with_calibration("calib.txt", "cam0=[100 0 10; 0 100 10; 0 0 1]\nbaseline=\n"),
        1,
        ["calib.txt", "baseline has no value"],
        True,
    ),
    (
        "calibration-fx-true",
        _predict_with_calibration("c.json", json.dumps({**OAKD, "fx": True})),
        1,
        ["c.json", "fx must be a finite number, got true"],
        True,
    ),
    (
        "calibration-region-of-3",
        _predict_with_calibration("c.json", json.dumps({**OAKD, "left_image_rect_normalized": [0, 0, 1]})),
        1,
        ["c.json", "left_image_rect_normalized must be 4 numbers"],
        True,
    ),
    ("calibration-a-folder", _predict_with_calibration("calib", None), 1, ["calib", "is a folder"], True),
    (
        "focal-nan",
        args_case("predict", "--model", "ad", *SYN, "--focal", "nan", "--baseline", "0.1"),
        2,
        ["--focal: expected float or null, got 'nan' (a finite number)"],
        True,
    ),
    (
        "output-among-inputs-outside-the-root",
        _output_among_inputs_outside_the_root,
        1,
        ["victim/scene_a is inside the dataset folder"],
        True,
    ),
    (
        "absolute-pattern",
        _absolute_pattern,
        1,
        ["is absolute", "patterns are relative to root", "--data.left '*/im0.png'"],
        True,
    ),
    (
        "dotdot-backslash-name-skip-existing",
        _dotdot_name_with_skip_existing,
        1,
        ["pair name 'stereo_folder/..", "must be a relative path without '..'"],
        True,
    ),
    (
        "pipeline-yaml-median-size-five",
        _pipeline_yaml("median_size: five\n"),
        1,
        ["pipe.yaml", "median_size must be an integer, got 'five'"],
        True,
    ),
    (
        "pipeline-yaml-sgm-yes-please",
        _pipeline_yaml("sgm: 'yes please'\n"),
        1,
        ["pipe.yaml", "sgm must be true or false"],
        True,
    ),
    (
        "config-empty",
        _config_file(""),
        2,
        ["c.yaml: the file is empty", "configs/demo.yaml"],
        True,
    ),  # "Unexpected config:"
    (
        "config-of-data-only",
        args_case("fit", "--config", "data/synthetic"),
        2,
        ["data/synthetic.yaml is a data config (datamodules.SyntheticDataModule)", "pass it as --data"],
        True,
    ),
    (
        "config-of-the-model-group",
        args_case("fit", "--config", "model/mccnn_fst_mb"),
        2,
        ["is a model config", "pass it as --model"],
        True,
    ),
    (
        "config-of-a-strategy",
        args_case("fit", "--config", "strategy/mil"),
        2,
        ["is a strategy config", "pass it as --strategy"],
        True,
    ),
    (
        "net-features-negative",
        args_case("fit", *SYN, "--model.net", "MCCNNFst", "--model.net.features", "-5"),
        1,
        ["MCCNNFst: features must be an int >= 1, got -5"],
        True,
    ),
    (
        "checkpoint-a-folder",
        lambda tmp, fm: (tmp / "run").mkdir() or ["test", *SYN, "--ckpt_path", str(tmp / "run")],
        2,
        ["--ckpt_path", "is a folder, not a checkpoint file"],
        True,
    ),
    ("checkpoint-preset-a-dict", _checkpoint_case(_preset_dict_checkpoint), 1, ["model.ckpt", "preset is dict"], True),
    ("predict-existing-output", _predict_existing, 1, ["001.pfm exists", "--overwrite"], True),
    ("predict-into-a-file", _predict_into_file, 1, ["out.txt", "is a file"], True),
    ("untrainable-model", args_case("fit", *SYN, "--model", "ad"), 1, ["no parameters to train"], True),
    (
        "missing-dataset-root",
        args_case("fit", "--data", "kitti2015", "--data.root", "/no/such/kitti", *SYN[2:]),
        1,
        ["/no/such/kitti"],
        True,
    ),
    (
        "unknown-kitti-release",
        args_case(
            "fit", "--data", "datamodules.KittiDataModule", "--data.root", "k", "--data.release", "kitti2016", *SYN[2:]
        ),
        2,
        ["--data.release:", "'kitti2012', 'kitti2015'", "kitti2016"],
        True,
    ),
    (
        "max-disparity-not-a-number",
        args_case("fit", *SYN, "--data.max_disparity", "abc"),
        2,
        ["--data.max_disparity: expected int or null, got 'abc'"],
        True,
    ),
    (
        "middlebury-family-as-a-number",
        args_case("test", "--model", "ad", "--data", "middlebury", "--data.root", "m", "--data.families", "[2001]"),
        2,
        ["--data.families: expected list[str] or null, got '[2001]'", "Got value: 2001", "quote numbers meant as text"],
        True,
    ),
    (
        "release-of-a-registered-kitti",
        args_case("fit", "--data", "kitti2015", "--data.root", "k", "--data.release", "kitti2012", *SYN[2:]),
        2,
        ["--data.release: not an argument of Kitti2015DataModule", "max_disparity, use_test_images"],
        True,
    ),
]


@pytest.mark.parametrize("make, code, needles, before_run", [c[1:] for c in BAD_INPUTS], ids=[c[0] for c in BAD_INPUTS])
def test_bad_input_is_one_line(make, code, needles, before_run, tmp_path, monkeypatch, capsys, fake_module):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("SSDM_DEBUG", raising=False)
    argv = make(tmp_path, fake_module)
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    err = capsys.readouterr().err.strip()
    assert exit_info.value.code == code, err[-3000:]
    assert err.startswith("ssdm: error: ") and len(err.splitlines()) == 1, err[-3000:]
    for needle in needles:
        assert needle in err
    assert not (tmp_path / "pwned").exists()
    if before_run:  # (a run folder made by the case itself holds checkpoints)
        runs = [p for p in (tmp_path / "runs").glob("*/version_*") if not (p / "checkpoints").is_dir()]
        assert not runs, f"a run folder was made before the error: {runs}"


@pytest.mark.parametrize("command", ["fit", "predict"])
def test_an_image_without_read_permission_is_one_line(command, tmp_path, monkeypatch, capsys, fake_module):
    """``chmod 000`` (emulated: the tests may run as root, whom permissions do not stop) was a traceback."""
    import builtins

    from datamodules import formats

    monkeypatch.chdir(tmp_path)
    root = _folder(tmp_path / "pairs", fake_module)
    locked = root / "scene_b" / "im1.png"

    def guarded(file, *args, **kwargs):
        if Path(file) == locked:
            raise PermissionError(13, "Permission denied", str(file))
        return builtins.open(file, *args, **kwargs)

    monkeypatch.setattr(formats, "open", guarded, raising=False)
    extra = ["--output_dir", str(tmp_path / "out"), "--model", "ad"] if command == "predict" else []
    with pytest.raises(SystemExit) as exit_info:
        main([command, *FOLDER, "--data.root", str(root), *extra])
    err = capsys.readouterr().err.strip()
    assert exit_info.value.code == 1 and err.startswith("ssdm: error: ") and len(err.splitlines()) == 1, err
    assert "scene_b/im1.png: cannot be read (Permission denied)" in err


def _read_only(monkeypatch) -> None:
    """A read-only filesystem, emulated (root writes anywhere): no temp file can be made."""
    import tempfile

    def refuse(*args, **kwargs):
        raise OSError(30, "Read-only file system")

    monkeypatch.setattr(tempfile, "TemporaryFile", refuse)


def test_predict_and_export_into_a_read_only_folder_are_one_line_before_any_work(tmp_path, monkeypatch, capsys):
    """Both were a traceback after the first pair (or the tracing)."""
    monkeypatch.chdir(tmp_path)
    _read_only(monkeypatch)
    for argv in (
        ["predict", "--model", "ad", *SYN, "--trainer.logger", "false", "--output_dir", "out"],
        ["export", "--weights", "mccnn_fst_kitti", "--format", "torchscript", "--output", "out/m.pt"],
    ):
        with pytest.raises(SystemExit) as exit_info:
            main(argv)
        err = capsys.readouterr().err.strip()
        assert exit_info.value.code == 1 and err.startswith("ssdm: error: ") and len(err.splitlines()) == 1, err
        assert "out is not writable (Read-only file system)" in err
    assert not list((tmp_path / "out").rglob("*.*"))


def test_export_onto_a_full_disk_is_one_line_and_keeps_the_earlier_file(tmp_path, monkeypatch, capsys):
    from datamodules import formats

    monkeypatch.chdir(tmp_path)
    (tmp_path / "m.pt").write_bytes(b"an earlier export")

    def full(source, target):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(formats.os, "replace", full)
    with pytest.raises(SystemExit) as exit_info:
        main(["export", "--weights", "mccnn_fst_kitti", "--format", "torchscript", "--output", "m.pt", "--overwrite"])
    err = capsys.readouterr().err.strip()
    assert exit_info.value.code == 1 and err.startswith("ssdm: error: ") and len(err.splitlines()) == 1, err
    assert "m.pt: cannot be written (No space left on device)" in err
    assert (tmp_path / "m.pt").read_bytes() == b"an earlier export" and not list(tmp_path.glob("*.tmp"))


def test_a_full_disk_mid_predict_names_the_file_and_keeps_what_is_whole(tmp_path, monkeypatch, capsys):
    from datamodules import formats

    monkeypatch.chdir(tmp_path)
    replace = os.replace

    def full(source, target):
        if str(target).endswith("001.pfm"):  # the second pair's map: the disk is full from here on
            raise OSError(28, "No space left on device")
        return replace(source, target)

    monkeypatch.setattr(formats.os, "replace", full)
    with pytest.raises(SystemExit) as exit_info:
        main(
            [
                "predict",
                "--model",
                "ad",
                *SYN,
                "--data.num_pairs",
                "3",
                "--trainer.logger",
                "false",
                "--output_dir",
                "out",
            ]
        )
    err = capsys.readouterr().err.strip()
    assert exit_info.value.code == 1 and err.startswith("ssdm: error: ") and len(err.splitlines()) == 1, err
    assert "synthetic/001.pfm: cannot be written (No space left on device)" in err and "--skip_existing true" in err
    assert (tmp_path / "out" / "synthetic" / "000.pfm").is_file()  # the first pair's outputs, whole
    assert not list((tmp_path / "out").rglob("*.tmp"))


def test_an_option_a_later_config_replaces_gets_a_warning(tmp_path, monkeypatch, capsys):
    """``--data.max_disparity 12 --config syn.yaml`` with 16 in the file ran at 16 without a word."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "syn.yaml").write_text(
        "data:\n  class_path: datamodules.SyntheticDataModule\n  init_args:\n    max_disparity: 16\n"
    )
    cli = main(["fit", "--data.max_disparity", "12", "--config", "syn.yaml", *SYN[2:], "--trainer.logger", "false"])
    err = capsys.readouterr().err
    assert cli.datamodule.scene_max_disparity == 16  # LightningCLI's order, kept, and said:
    assert "[ssdm] warning: --data.max_disparity 12 is replaced by syn.yaml's data.max_disparity: 16" in err
    main(["fit", "--config", "syn.yaml", "--data.max_disparity", "12", *SYN[2:], "--trainer.logger", "false"])
    assert "warning" not in capsys.readouterr().err  # after it, the option wins: nothing to say


def test_debug_shows_the_traceback(tmp_path, monkeypatch, fake_module):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("SSDM_DEBUG", "1")
    # the traceback of the whole chain: jsonargparse's Union error raised from the DataError
    with pytest.raises(ValueError, match="lines_per_batch must be an int >= 1, got 0") as error:
        main(["fit", *SYN, "--data.lines_per_batch", "0"])
    assert isinstance(_user_error(error.value), DataError)
