"""bf16 autocast (Lightning's bf16-mixed): where similarities accumulate, and a run from fit to predict."""

from __future__ import annotations

import platform
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import zoo
from datamodules import SyntheticDataModule
from ssdm_lightning.system.hardware import bf16_warning, cpu_has_native_bf16
from ssdm_lightning.training.module import SSDMModule
from zoo.similarity import band_similarity


def _strips(seed: int = 0, lines: int = 3, width: int = 40) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    return torch.randn(lines, 1, 9, width, generator=gen), torch.randn(lines, 1, 9, width, generator=gen)


def test_bands_under_autocast_are_float32_products_of_bf16_descriptors():
    metric = zoo.get_model("mccnn_fst")
    left, right = _strips()
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        ref, pos = metric.embed_lines(left, "left"), metric.embed_lines(right, "right")
        band = metric.similarity(ref, pos, 12)
        cells = metric.cell_similarity(ref, pos, torch.tensor([0, 2]), torch.tensor([20, 30]), torch.tensor([3, 12]))
    assert ref.dtype == torch.bfloat16  # the convolutions ran in bf16
    assert band.dtype == torch.float32 and cells.dtype == torch.float32
    # the products and sums in float32: the band of the bf16 descriptors widened, computed without autocast
    expected = band_similarity(ref.float(), pos.float(), 12, scale=0.5, offset=0.5)
    torch.testing.assert_close(band, expected, rtol=0, atol=0)
    torch.testing.assert_close(cells, expected[[0, 2], [20, 30], [3, 12]], rtol=1e-6, atol=1e-6)
    # and close to float32 throughout (one bf16 rounding of each descriptor)
    with torch.no_grad():
        exact = metric.similarity(metric.embed_lines(left), metric.embed_lines(right, "right"), 12)
    finite = torch.isfinite(exact)
    assert (band[finite] - exact[finite]).abs().max() < 0.02


def test_whole_image_volume_under_autocast_is_float32():
    metric = zoo.get_model("mccnn_fst")
    left, right = _strips(1, lines=1, width=48)
    image_l, image_r = left[:, :, :], right[:, :, :]
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        volume = metric.cost_volume(image_l, image_r, 10)
    assert volume.dtype == torch.float32 and volume.shape == (1, 11, 9, 48)


@pytest.mark.parametrize("strategy", ["contrastive_dp", "mil", "supervised"])
def test_bf16_mixed_runs_fit_test_and_predict_with_the_pipeline(strategy, tmp_path, cpu_trainer):
    torch.manual_seed(0)
    module = SSDMModule(strategy=strategy, lr=1e-2, pipeline="middlebury")
    data = SyntheticDataModule(
        height=40, width=48, max_disparity=6, lines_per_batch=8, batches_per_epoch=2, block_height=4, pairs_per_batch=2
    )
    trainer = cpu_trainer(max_steps=2, precision="bf16-mixed", limit_val_batches=1, default_root_dir=tmp_path)
    trainer.fit(module, data)
    assert torch.isfinite(trainer.callback_metrics["train/loss"])
    assert torch.isfinite(trainer.callback_metrics["val/wta_error"])
    trainer.test(module, data, verbose=False)
    assert torch.isfinite(trainer.callback_metrics["test/pipeline_error"])
    (prediction, *_) = trainer.predict(module, data)
    assert prediction["disparity"].dtype == torch.float32 and torch.isfinite(prediction["disparity"]).all()


def test_bf16_warning_only_on_a_cpu_without_native_bf16(monkeypatch):
    import ssdm_lightning.system.hardware as hardware

    assert bf16_warning("32-true", "cpu") is None
    assert bf16_warning("bf16-mixed", "cuda") is None
    monkeypatch.setattr(hardware, "cpu_flags", lambda: {"avx2", "fma"})
    message = bf16_warning("bf16-mixed", "cpu")
    assert message.startswith("[ssdm] warning: --trainer.precision bf16-mixed") and "\n" not in message
    assert "amx_bf16" in message and "--trainer.precision 32" in message
    monkeypatch.setattr(hardware, "cpu_flags", lambda: {"avx2", "amx_bf16"})
    assert bf16_warning("bf16-mixed", "cpu") is None
    assert cpu_has_native_bf16({"avx512_bf16"}) and not cpu_has_native_bf16({"avx2"})
    assert cpu_has_native_bf16(set()) is None  # flags unknown: no warning, no claim


RSS_AFTER_FREE = """
import sys, torch
from ssdm_lightning.system.hardware import retain_freed_memory
def rss_mb():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096 / 2**20
took = retain_freed_memory() if sys.argv[1] == "retain" else False
before = rss_mb()
block = torch.ones(300 * 2**18)  # 300 MB, touched
del block
print(took, round(rss_mb() - before))
"""


@pytest.mark.integration
@pytest.mark.skipif(
    not Path("/proc/self/statm").exists() or platform.libc_ver()[0] != "glibc", reason="glibc on Linux only"
)
def test_retain_freed_memory_keeps_a_freed_block_for_the_next_step():
    # in a fresh process each (the setting is the process's): without it glibc unmaps the block on free
    kept = {}
    for mode in ("default", "retain"):
        out = subprocess.run([sys.executable, "-c", RSS_AFTER_FREE, mode], capture_output=True, text=True, check=True)
        took, grown = out.stdout.split()
        kept[mode] = (took, int(grown))
    assert kept["default"][0] == "False" and kept["default"][1] < 50, kept
    assert kept["retain"][0] == "True" and kept["retain"][1] > 250, kept
