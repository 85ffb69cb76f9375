"""Inference speed settings: the towers' precision (``precision="auto"``), the prefetched pairs of `ssdm
predict` and its pairs-per-second line. No timings are asserted."""

from __future__ import annotations

import threading

import numpy as np
import pytest
import torch

import zoo
from datamodules import make_synthetic_pair
from datamodules.base import prefetched
from ssdm_lightning.cli.command import main
from ssdm_lightning.inference import PredictOptions, disparity
from ssdm_lightning.inference import pair as inference  # _say_once lives beside the precision it reports
from ssdm_lightning.system import hardware
from ssdm_lightning.system.hardware import tower_precision


@pytest.fixture(scope="module")
def pair():
    return make_synthetic_pair(48, 96, 16, 0)


@pytest.fixture(autouse=True)
def _fresh_lines():
    inference._say_once.cache_clear()  # every test sees its own one line
    yield
    inference._say_once.cache_clear()


@pytest.mark.parametrize(
    ("flags", "expected"),
    [({"avx2", "fma"}, None), ({"avx2", "avx512_bf16"}, torch.bfloat16), ({"amx_bf16", "amx_tile"}, torch.bfloat16)],
)
def test_auto_picks_bf16_only_where_the_cpu_has_native_bf16(flags, expected):
    dtype, line = tower_precision("auto", "cpu", flags=flags)
    assert dtype is expected
    if expected is None:
        assert line.startswith("[ssdm] precision auto: float32") and "amx_bf16, avx512_bf16" in line
        assert "\n" not in line
    else:
        assert line is None


def test_explicit_precisions_and_unreadable_flags():
    assert tower_precision("32", "cpu", flags={"avx512_bf16"}) == (None, None)
    dtype, line = tower_precision("bf16", "cpu", flags={"avx2"})
    assert dtype is torch.bfloat16 and "slower" in line  # as asked, with a warning
    assert tower_precision("bf16", "cpu", flags={"amx_bf16"}) == (torch.bfloat16, None)
    dtype, line = tower_precision("auto", "cpu", flags=set())  # not Linux: nothing to read
    assert dtype is None and "cannot be read" in line
    with pytest.raises(ValueError, match="unknown precision 'fp16'"):
        tower_precision("fp16")
    with pytest.raises(ValueError, match="precision must be one of 32, bf16, auto"):
        PredictOptions(precision="16")


def _record_autocast(monkeypatch) -> list:
    seen = []
    embed = zoo.MCCNNFst._embed

    def recording(self, image, side, pad_height):
        seen.append(torch.get_autocast_dtype("cpu") if torch.is_autocast_enabled("cpu") else None)
        return embed(self, image, side, pad_height)

    monkeypatch.setattr(zoo.MCCNNFst, "_embed", recording)
    return seen


def test_auto_without_native_bf16_is_float32_and_says_so_once(monkeypatch, capsys, pair):
    monkeypatch.setattr(hardware, "cpu_flags", lambda: {"avx2", "fma"})
    seen = _record_autocast(monkeypatch)
    kwargs = dict(weights="mccnn_fst_kitti", pipeline=None, max_disparity=16, device="cpu")
    auto = disparity(pair.left, pair.right, precision="auto", **kwargs)
    disparity(pair.left, pair.right, precision="auto", **kwargs)
    lines = [line for line in capsys.readouterr().out.splitlines() if "precision auto" in line]
    assert len(lines) == 1 and "float32" in lines[0]
    assert seen and all(dtype is None for dtype in seen)
    np.testing.assert_array_equal(auto, disparity(pair.left, pair.right, precision="32", **kwargs))


def test_auto_with_native_bf16_runs_the_towers_under_bf16_autocast(monkeypatch, capsys, pair):
    monkeypatch.setattr(hardware, "cpu_flags", lambda: {"avx2", "avx512_bf16"})
    seen = _record_autocast(monkeypatch)
    d, volume = disparity(
        pair.left, pair.right, "mccnn_fst_kitti", None, 16, device="cpu", precision="auto", return_cost_volume=True
    )
    assert seen and all(dtype is torch.bfloat16 for dtype in seen)
    assert volume.dtype == np.float32 and d.shape == pair.left.shape  # similarities stay float32
    assert "precision auto" not in capsys.readouterr().out


def test_prefetched_keeps_order_loads_ahead_and_raises_at_the_item():
    loaded, used = [], []

    def items():
        for k in range(5):
            loaded.append(k)
            yield k

    for k in prefetched(items()):
        used.append(k)
        assert len(loaded) - len(used) <= 1  # one item ahead at most
    assert used == [0, 1, 2, 3, 4]

    def failing():
        yield 0
        raise OSError("pair 1 is unreadable")

    got = []
    with pytest.raises(OSError, match="unreadable"):
        for k in prefetched(failing()):
            got.append(k)
    assert got == [0]
    before = threading.active_count()
    for _ in prefetched(iter(range(100))):
        break  # stopping early lets the thread go
    for _ in range(50):
        if threading.active_count() <= before:
            break
        threading.Event().wait(0.02)
    assert threading.active_count() <= before


def test_predict_prints_pairs_per_second_and_takes_precision(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(hardware, "cpu_flags", lambda: {"avx2"})
    main(["predict", "--model", "ad", "--data", "synthetic", "--trainer.accelerator", "cpu",
          "--trainer.enable_progress_bar", "false", "--trainer.logger", "false", "--output_dir", str(tmp_path / "o"),
          "--trainer.limit_predict_batches", "2", "--precision", "auto"])  # fmt: skip
    out = capsys.readouterr().out
    assert "[ssdm] predicted 2 pair(s) in " in out and " pairs/s" in out
    # the closing line says where they went
    assert out.strip().splitlines()[-1].endswith(f"pairs/s; wrote them to {(tmp_path / 'o').resolve()}"), out
    assert sum("precision auto: float32" in line for line in out.splitlines()) == 1
    with pytest.raises(SystemExit):
        main(["predict", "--model", "ad", "--data", "synthetic", "--trainer.accelerator", "cpu",
              "--trainer.logger", "false", "--output_dir", str(tmp_path / "p"), "--precision", "half"])  # fmt: skip
    assert "precision must be one of 32, bf16, auto" in capsys.readouterr().err
