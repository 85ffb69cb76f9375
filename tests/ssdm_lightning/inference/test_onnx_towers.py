"""The towers in onnxruntime: the same volume as torch's up to rounding, and torch's own result wherever
onnxruntime cannot run (missing, a metric without a tower, a failure), each said in one line."""

from __future__ import annotations

import pytest
import torch

import zoo
from datamodules import make_synthetic_pair
from datamodules.lines import pair_to_sample
from ssdm_lightning.inference import PredictOptions, onnx_towers, predict_pair
from ssdm_lightning.inference import pair as pair_module
from ssdm_lightning.pipeline import PipelineConfig


@pytest.fixture(scope="module")
def images():
    sample = pair_to_sample(make_synthetic_pair(40, 80, 12, 3))
    return sample["left"][None], sample["right"][None]


@pytest.fixture(autouse=True)
def fresh_lines():
    # each test sees its own one-line messages (they are said once per process)
    pair_module._say_once.cache_clear()
    onnx_towers._say_once.cache_clear()
    yield


def _metric(name: str = "mccnn_fst", **kwargs):
    torch.manual_seed(0)
    return zoo.get_model(name, preset="kitti", **kwargs).eval()


@pytest.mark.parametrize("name", ["mccnn_fst", "siamese_unshared", "l2_embedding"])
def test_onnxruntime_towers_give_torchs_volume(images, name):
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnx")
    left, right = images
    metric = _metric(name)
    metric.row_chunk = 16  # 40 rows in three chunks, each with its halo
    towers = onnx_towers.OnnxTowers.export(metric)
    assert (towers.sessions["left"] is towers.sessions["right"]) == metric.shared_towers
    with torch.no_grad():
        expected = metric.cost_volume(left, right, 12)
    got = towers.cost_volume(left, right, 12)
    finite = torch.isfinite(expected)
    assert torch.equal(finite, torch.isfinite(got))
    torch.testing.assert_close(got[finite], expected[finite], atol=2e-5, rtol=0)
    # the WTA map through predict_pair: at most a few pixels of rounding apart
    options = PredictOptions(dense=False, tower_backend="onnxruntime")
    ort_map = predict_pair(metric, left, right, 12, None, options, metric.similarity_kind).disparity
    torch_map = predict_pair(
        metric, left, right, 12, None, PredictOptions(dense=False), metric.similarity_kind
    ).disparity
    assert (ort_map != torch_map).float().mean() < 0.002


def test_the_export_is_kept_while_the_weights_stay(images):
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnx")
    metric = _metric()
    first = onnx_towers.exported_towers(metric)
    assert onnx_towers.exported_towers(metric) is first
    with torch.no_grad():
        next(metric.parameters()).mul_(0.5)  # new weights: exported again
    assert onnx_towers.exported_towers(metric) is not first


def test_without_onnxruntime_the_towers_run_in_torch_said_once(images, monkeypatch, capsys):
    left, right = images
    metric = _metric()
    monkeypatch.setattr(onnx_towers, "onnxruntime_installed", lambda: False)
    torch_map = predict_pair(metric, left, right, 12, None, PredictOptions(dense=False), "cosine01").disparity
    for _ in range(2):
        got = predict_pair(
            metric, left, right, 12, None, PredictOptions(dense=False, tower_backend="onnxruntime"), "cosine01"
        ).disparity
        assert torch.equal(got, torch_map)  # torch's result, bit for bit
    lines = [line for line in capsys.readouterr().out.splitlines() if "onnxruntime" in line]
    assert lines == ["[ssdm] onnxruntime is not installed (pip install 'ssdm[export]'); the towers run in torch"]
    # "auto" falls back without a word: torch is what it would pick anyway
    predict_pair(metric, left, right, 12, None, PredictOptions(dense=False, tower_backend="auto"), "cosine01")
    assert "onnxruntime" not in capsys.readouterr().out


def test_a_failing_onnxruntime_gives_torchs_result_with_one_line(images, monkeypatch, capsys):
    left, right = images
    metric = _metric()

    class Broken:
        def cost_volume(self, *args, **kwargs):
            raise RuntimeError("Non-zero status code returned while running Conv node\nsecond line")

    monkeypatch.setattr(onnx_towers, "onnxruntime_installed", lambda: True)
    monkeypatch.setattr(onnx_towers, "exported_towers", lambda m: Broken())
    config = PipelineConfig.preset("middlebury")
    expected = predict_pair(metric, left, right, 12, config, PredictOptions(), "cosine01")
    got = predict_pair(metric, left, right, 12, config, PredictOptions(tower_backend="onnxruntime"), "cosine01")
    assert torch.equal(got.disparity, expected.disparity) and torch.equal(got.mask, expected.mask)
    out = capsys.readouterr().out
    assert (
        "[ssdm] onnxruntime failed (Non-zero status code returned while running Conv node); the towers run in torch"
        in out
    )
    assert "second line" not in out


def test_what_onnxruntime_cannot_take_is_refused_or_said(images, capsys):
    with pytest.raises(ValueError, match="tower_backend must be one of torch, onnxruntime, auto, got 'ort'"):
        PredictOptions(tower_backend="ort")
    with pytest.raises(ValueError, match="runs the towers in float32"):
        PredictOptions(tower_backend="onnxruntime", precision="bf16")
    left, right = images
    ad = zoo.get_model("ad")
    got = predict_pair(ad, left, right, 12, None, PredictOptions(tower_backend="onnxruntime"), "negate").disparity
    assert torch.equal(got, predict_pair(ad, left, right, 12, None, PredictOptions(), "negate").disparity)
    if onnx_towers.onnxruntime_installed():
        assert "AbsoluteDifference has no tower for onnxruntime; it runs in torch" in capsys.readouterr().out


@pytest.mark.parametrize("speedup", [2.0, 0.5])
def test_auto_takes_onnxruntime_only_where_its_tower_measured_faster(images, monkeypatch, capsys, speedup):
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnx")
    left, right = images
    metric = _metric()
    monkeypatch.setattr(onnx_towers.OnnxTowers, "speedup", lambda self, image: speedup)
    torch_map = predict_pair(metric, left, right, 12, None, PredictOptions(dense=False), "cosine01").disparity
    auto = PredictOptions(dense=False, tower_backend="auto")
    maps = [predict_pair(metric, left, right, 12, None, auto, "cosine01").disparity for _ in range(2)]
    lines = [line for line in capsys.readouterr().out.splitlines() if "auto" in line]
    where = "run in onnxruntime" if speedup > 1 else "stay in torch"
    assert lines == [
        f"[ssdm] tower_backend auto: onnxruntime's tower ran {speedup:.2f}x torch's here: the towers {where}"
    ]
    if speedup < 1:
        assert all(torch.equal(m, torch_map) for m in maps)  # torch's own result
    else:
        assert all((m != torch_map).float().mean() < 0.002 for m in maps)
