"""`ssdm export`: the metric's tower as TorchScript or ONNX gives the same WTA map as torch on a real pair
(Middlebury Motorcycle from scikit-image, cropped for speed); bad formats and weights are one-line errors."""

from __future__ import annotations

import pytest
import torch

import zoo
from datamodules import load_motorcycle
from datamodules.lines import pair_to_sample
from ssdm_lightning.cli import main
from ssdm_lightning.export import ExportError, export_metric, similarity_from_descriptors
from ssdm_lightning.metrics import wta_disparity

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
    main(["export", "--model.pretrained", "mccnn_fst_kitti", "--format", "torchscript", "--output", str(tmp_path / "t.pt")])
    assert (tmp_path / "t.pt").is_file() and "exported the mccnn_fst tower" in capsys.readouterr().out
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
