"""Distributed training with Lightning's own DDP (gloo, 2 CPU processes)."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from datamodules.sampling import LineBatchSampler


@pytest.mark.parametrize("world", [1, 2, 3])
def test_sampler_shards_without_duplicates(world):
    keys = []
    for rank in range(world):
        sampler = LineBatchSampler(10, rank, world)
        sampler.set_epoch(3)
        mine = list(sampler)
        assert len(mine) == len(sampler) == 10 // world
        keys += mine
    assert len(set(keys)) == len(keys) == (10 // world) * world
    assert all(epoch == 3 for epoch, _ in keys)


def test_sampler_resumes_mid_epoch():
    sampler = LineBatchSampler(6)
    sampler.resume_at(4)
    assert list(sampler) == [(0, 4), (0, 5)]
    assert len(list(sampler)) == 6  # only the next pass is shortened


@pytest.fixture
def ssdm_rows(quick_args, run_checkout_command):
    """``ssdm_rows(cwd, command, *extra)``: the rows of the metrics.csv a one-epoch run of ``command`` logs."""

    def rows(cwd: Path, command: str, *extra: str) -> list[dict]:
        args = [
            command,
            "--model",
            "mccnn_fst",
            "--strategy",
            "contrastive_dp",
            *quick_args(batches_per_epoch=4),  # the fits set their own lines per batch; validation reads whole pairs
            "--trainer.max_epochs",
            "1",
            "--trainer.num_sanity_val_steps",
            "0",
            "--trainer.logger",
            "lightning.pytorch.loggers.CSVLogger",
            "--trainer.logger.save_dir",
            "logs",
            "--model.lr",
            "0.01",
            *extra,
        ]
        proc = run_checkout_command(cwd, *args, timeout=400)
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
        metrics = max(cwd.glob("logs/*/version_*/metrics.csv"), key=lambda p: p.stat().st_mtime)
        with open(metrics) as f:
            return list(csv.DictReader(f))

    return rows


def _last(rows: list[dict], key: str) -> float:
    return [float(r[key]) for r in rows if r.get(key)][-1]


@pytest.mark.integration
def test_ddp_two_processes_matches_single_process(tmp_path, ssdm_rows):
    ddp, single = tmp_path / "ddp", tmp_path / "single"
    ddp.mkdir()
    single.mkdir()
    # 2 processes x 4 lines a step against 1 process x 8 lines: the same global batch size and steps
    rows_ddp = ssdm_rows(
        ddp, "fit", "--trainer.strategy", "ddp", "--trainer.devices", "2", "--data.lines_per_batch", "4"
    )
    rows_single = ssdm_rows(
        single, "fit", "--trainer.devices", "1", "--data.lines_per_batch", "8", "--data.batches_per_epoch", "2"
    )
    wta_ddp, wta_single = _last(rows_ddp, "val/wta_error"), _last(rows_single, "val/wta_error")
    # different lines, same amount of data: the errors agree to within a few points
    assert abs(wta_ddp - wta_single) < 10.0, (wta_ddp, wta_single)
    assert _last(rows_ddp, "step") == _last(rows_single, "step")

    # the metric reduced across the 2 processes equals a single process validating the same weights
    (last,) = ddp.glob("logs/*/version_0/checkpoints/last.ckpt")
    rows_check = ssdm_rows(ddp, "validate", "--trainer.devices", "1", "--ckpt_path", str(last))
    assert _last(rows_check, "val/wta_error") == pytest.approx(wta_ddp, abs=1e-4)
