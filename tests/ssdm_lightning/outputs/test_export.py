"""`ssdm export`: the metric's tower as TorchScript or ONNX gives the same WTA map as torch on a real pair
(Middlebury Motorcycle from scikit-image, cropped for speed); bad formats and weights are one-line errors."""

from __future__ import annotations

import pytest
import torch

import zoo
from datamodules import load_motorcycle
from datamodules.lines import pair_to_sample
from ssdm_lightning.cli.command import main
from ssdm_lightning.evaluation.metrics import wta_disparity
from ssdm_lightning.outputs.export import ExportError, export_metric, similarity_from_descriptors

# the share of pixels whose WTA disparity may differ from torch's (float reassociation can flip near-ties)
WTA_TOLERANCE = 0.001
MAX_DISPARITY = 48


@pytest.fixture(scope="module")
def motorcycle():
    sample = pair_to_sample(load_motorcycle(MAX_DISPARITY))
    crop = (slice(150, 278), slice(200, 456))  # 128 x 256 of the real pair
    return sample["left"][None][..., crop[0], crop[1]], sample["right"][None][..., crop[0], crop[1]]


def _torch_wta(metric, left, right):
    with torch.no_grad():
        return wta_disparity(metric.cost_volume(left, right, MAX_DISPARITY))


def test_torchscript_tower_gives_the_same_wta(tmp_path, motorcycle):
    left, right = motorcycle
    metric = zoo.pretrained("mccnn_fst_kitti")
    path = export_metric(metric, tmp_path / "tower", "torchscript")
    assert path.name == "tower.pt"
    tower = torch.jit.load(str(path))
    with torch.no_grad():
        fl, fr = tower(left), tower(right)  # another size than the tracing example
        torch.testing.assert_close(fl, metric.embed(left), atol=1e-5, rtol=1e-5)
        volume = similarity_from_descriptors(metric, fl, fr, MAX_DISPARITY)
    differ = (wta_disparity(volume) != _torch_wta(metric, left, right)).float().mean().item()
    assert differ <= WTA_TOLERANCE


def test_onnx_tower_gives_the_same_wta(tmp_path, motorcycle):
    ort = pytest.importorskip("onnxruntime")
    left, right = motorcycle
    metric = zoo.pretrained("mccnn_fst_mb")
    path = export_metric(metric, tmp_path / "tower.onnx", "onnx")
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    fl, fr = (torch.from_numpy(session.run(None, {"image": im.numpy()})[0]) for im in (left, right))
    torch.testing.assert_close(fl, metric.embed(left), atol=1e-4, rtol=1e-4)
    volume = similarity_from_descriptors(metric, fl, fr, MAX_DISPARITY)
    differ = (wta_disparity(volume) != _torch_wta(metric, left, right)).float().mean().item()
    assert differ <= WTA_TOLERANCE


def test_export_command(tmp_path, capsys):
    main(
        [
            "export",
            "--model.pretrained",
            "mccnn_fst_kitti",
            "--format",
            "torchscript",
            "--output",
            str(tmp_path / "t.pt"),
        ]
    )
    assert (
        tmp_path / "t.pt"
    ).is_file() and "exported the mccnn_fst_skip tower of mccnn_fst_kitti" in capsys.readouterr().out
    for argv, needle in [
        (["--format", "tflite"], "unknown export format 'tflite'; valid: onnx, torchscript"),
        (["--weights", "nope"], "unknown weights 'nope'"),
        (["--weights", "ad"], "no network to export"),
        (["--ckpt_path", str(tmp_path / "no.ckpt")], "does not exist"),
    ]:
        with pytest.raises(SystemExit) as exit_info:
            main(["export", *argv, "--output", str(tmp_path / "x")])
        err = capsys.readouterr().err.strip().splitlines()
        assert exit_info.value.code == 2 and len(err) == 1 and needle in err[0], err
    assert not list(tmp_path.glob("x*"))
    with pytest.raises(ExportError, match="unknown export format"):
        export_metric(zoo.pretrained("mccnn_fst_kitti"), tmp_path / "y", "caffe")


def _export_fails(argv, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["export", "--format", "torchscript", *argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("ssdm: error: "), err
    return exit_info.value.code, err[0]


def test_export_keeps_what_the_user_has(tmp_path, capsys, monkeypatch):
    # an existing file is refused (exit 1) and left byte for byte; --overwrite true replaces it; a folder gets
    # a file named after the weights; the file has the mode a plain open() gives (not mkstemp's 0600)
    target = tmp_path / "t.pt"
    target.write_bytes(b"the user's own file")
    code, err = _export_fails(["--output", str(target)], capsys)
    assert code == 1 and f"{target} exists; pass --overwrite true" in err
    assert target.read_bytes() == b"the user's own file"
    main(["export", "--format", "torchscript", "--output", str(target), "--overwrite", "true"])
    assert torch.jit.load(str(target))(torch.zeros(1, 1, 20, 30)).shape == (
        1,
        96,
        20,
        30,
    )  # 64 maps of the 11x11 patch, 32 of the 5x5
    assert oct(target.stat().st_mode & 0o777) == oct(0o666 & ~_umask())
    main(["export", "--format", "torchscript", "--output", str(tmp_path)])
    assert (tmp_path / "mccnn_fst_kitti.pt").is_file()
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp file left
    with pytest.raises(FileExistsError, match="overwrite=True"):
        export_metric(zoo.pretrained("mccnn_fst_kitti"), target, "torchscript")
    # bad sizes and flags: one line, exit 2; ONNX without its package: one line naming the extra, exit 1
    for argv, needle in [
        (["--height", "0"], "argument --height: expected a whole number of at least 1, got '0'"),
        (["--width", "wide"], "argument --width: expected a whole number of at least 1, got 'wide'"),
        (["--overwrite", "maybe"], "argument --overwrite: expected true or false, got 'maybe'"),
    ]:
        assert _export_fails([*argv, "--output", str(tmp_path / "x")], capsys) == (
            2,
            f"ssdm: error: ssdm export: {needle}",
        )
    monkeypatch.setattr("importlib.util.find_spec", lambda name, *a: None)
    code, err = _export_fails(["--format", "onnx", "--output", str(tmp_path / "x")], capsys)
    assert code == 1 and "pip install 'ssdm[export]'" in err
    assert not list(tmp_path.glob("x*"))


def _umask() -> int:
    import os

    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@pytest.mark.parametrize("settings", [{"pool_radius": 1}, {"guide_gamma": 0.5}], ids=["pooled", "guided"])
def test_torchscript_tower_of_a_pooled_or_guided_metric_gives_the_same_descriptors(tmp_path, motorcycle, settings):
    # pooling and guided convolutions are traced as plain ops (no autograd Function under no_grad), and the
    # trace runs at another size than the example
    left, _ = motorcycle
    metric = zoo.MCCNNFstSkip(preset="middlebury", **settings)
    metric.load_state_dict(zoo.pretrained("mccnn_fst_mb").state_dict())
    tower = torch.jit.load(str(export_metric(metric.eval(), tmp_path / "tower", "torchscript")))
    with torch.no_grad():
        torch.testing.assert_close(tower(left), metric.embed(left), atol=1e-5, rtol=1e-5)
