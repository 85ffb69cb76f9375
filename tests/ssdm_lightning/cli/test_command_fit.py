"""A few `fit` steps through the real CLI on generated data; `test` reproduces the trained number."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
import torch

from ssdm_lightning.cli.command import main

SYNTHETIC = [
    "--data",
    "synthetic",
    "--data.lines_per_batch",
    "4",
    "--data.batches_per_epoch",
    "3",
    "--trainer.max_steps",
    "3",
    "--trainer.accelerator",
    "cpu",
    "--trainer.enable_progress_bar",
    "false",
    "--model.lr",
    "0.001",
]


def _run_dirs(root: Path) -> list[Path]:
    return sorted((root / "runs" / "ssdm").glob("version_*"))


def test_fit_then_test_reproduces_number(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    main(["fit", "--model", "mccnn_fst", "--strategy", "contrastive_dp", *SYNTHETIC])
    (run,) = _run_dirs(tmp_path)
    last = run / "checkpoints" / "last.ckpt"
    state = torch.load(last, weights_only=False)
    assert state["global_step"] == 3  # the final step, not the last multiple
    # the trained metric comes out of the checkpoint without Lightning
    from ssdm_lightning.training.module import metric_from_checkpoint

    for k, v in metric_from_checkpoint(last).state_dict().items():
        torch.testing.assert_close(v, state["state_dict"][f"metric.{k}"])
    assert (run / "config.yaml").is_file()
    comparison = json.loads((run / "comparison.json").read_text())
    assert any("untrained" in k for k in comparison) and any(k.startswith("ad ") for k in comparison)
    trained = comparison["mccnn_fst trained (contrastive_dp, 3 steps)"]  # the strategy by its short name
    out = capsys.readouterr().out
    assert "logs:" in out and "checkpoints:" in out

    # a second run never overwrites the first, and `test` reproduces the number measured after training
    cli = main(["test", *SYNTHETIC, "--ckpt_path", "last", "--model.pipeline", "kitti2015"])
    runs = _run_dirs(tmp_path)
    assert len(runs) == 2 and last.is_file()
    assert 100 * cli.trainer.callback_metrics["test/wta_error"].item() == pytest.approx(trained, abs=1e-4)
    # and the left-right consistent share, logged and in the table, is the one the comparison printed
    shares = json.loads((run / "comparison_lr_consistent.json").read_text())
    share = shares["mccnn_fst trained (contrastive_dp, 3 steps)"]
    assert 100 * cli.trainer.callback_metrics["test/wta_lr_consistent"].item() == pytest.approx(share, abs=1e-4)
    # the user's evaluation settings survive the checkpoint's hyper-parameters
    assert cli.model.hparams.pipeline == "kitti2015"
    assert "test/pipeline_error" in cli.trainer.callback_metrics
    assert f"--ckpt_path last: {last.relative_to(tmp_path)}" in capsys.readouterr().out
    # the per-image table is printed and written into the test run's folder
    assert (runs[1] / "test_results.csv").is_file() and (runs[1] / "test_results.json").is_file()
    header = (runs[1] / "test_results.csv").read_text().splitlines()[0]
    assert header.split(",")[1:] == [
        "wta_error",
        "pipeline_error",
        "wta_error_all",
        "pipeline_error_all",
        "wta_lr_consistent",
        "n",
    ]


def test_predict_writes_disparities_and_refuses_to_overwrite(tmp_path, monkeypatch, capsys):
    from datamodules import make_synthetic_pair, read_pfm

    monkeypatch.chdir(tmp_path)
    out = tmp_path / "out"
    args = ["predict", "--model", "ad", *SYNTHETIC, "--output_dir", str(out), "--model.pipeline", "kitti2015"]
    main(args)
    written = sorted(p.relative_to(out).as_posix() for p in out.rglob("*.*"))
    assert written == [
        "color/synthetic/000.png", "color/synthetic/001.png",
        "synthetic/000.pfm", "synthetic/000_mask.png", "synthetic/001.pfm", "synthetic/001_mask.png",
    ]  # fmt: skip
    disparity, valid = read_pfm(out / "synthetic" / "000.pfm")
    gt = make_synthetic_pair(48, 96, 16, 0)
    assert disparity.shape == gt.disparity.shape and valid.all()
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_info:
        main(args)
    err = capsys.readouterr().err
    assert exit_info.value.code == 1 and "000" in err and "exists" in err and len(err.strip().splitlines()) == 1


def test_runs_without_logger_never_overwrite_config_or_tables(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for _ in range(2):
        main(["test", "--model", "ad", *SYNTHETIC, "--trainer.logger", "false"])
    names = sorted(p.name for p in (tmp_path / "runs").iterdir())
    assert names == [
        "config-2.yaml",
        "config.yaml",
        "test_results-2.csv",
        "test_results-2.json",
        "test_results.csv",
        "test_results.json",
    ]


def test_fit_on_unlabelled_folder_reports_no_gt_instead_of_nan(tmp_path, monkeypatch, capsys, fake_module):
    """A rig without GT (ETH3D two-view, a user's own pairs): the comparison says nothing was measured, and
    comparison.json stays strict JSON (null, not NaN)."""
    import numpy as np

    # the fake folder's im0 / im1 pairs; its GT files are not named to the datamodule, so the pairs are unlabelled
    fake_module.make_folder(tmp_path / "pairs", np.random.default_rng(0))
    monkeypatch.chdir(tmp_path)
    data = ["--data", "stereo_folder", "--data.root", str(tmp_path / "pairs"), "--data.max_disparity", "8"]
    fit = main(
        [
            "fit",
            *data,
            "--data.lines_per_batch",
            "4",
            "--data.block_height",  # the generated pairs are small: single lines
            "1",
            "--data.batches_per_epoch",
            "2",
            "--trainer.max_steps",
            "2",
            "--trainer.accelerator",
            "cpu",
            "--trainer.enable_progress_bar",
            "false",
        ]
    )
    out = capsys.readouterr().out
    # the validation at the epoch's end logged the share (and no error: there is none to give)
    assert 0.0 < fit.trainer.callback_metrics["val/wta_lr_consistent"].item() <= 1.0
    assert not [k for k in fit.trainer.callback_metrics if k.startswith("val/") and k != "val/wta_lr_consistent"]
    assert "no validation pair has ground truth, so no WTA error" in out and "nan" not in out
    (run,) = _run_dirs(tmp_path)
    text = (run / "comparison.json").read_text()
    assert "NaN" not in text and all(v is None for v in json.loads(text).values())
    # what the unlabelled pairs do give: each WTA's left-right consistent share, printed and written
    shares = json.loads((run / "comparison_lr_consistent.json").read_text())
    assert list(shares) == list(json.loads(text)) and len(shares) == 3
    for label, share in shares.items():
        assert 0.0 <= share <= 100.0 and re.search(rf"{re.escape(label)}\s+{share:.2f}\n", out)
    # `test` on the same pairs: the table's errors are nan, said so once, and the share is the trained one's
    cli = main(["test", *data, "--ckpt_path", "last", "--trainer.accelerator", "cpu"])
    out = capsys.readouterr().out
    assert "no test pair has ground truth, so every error is nan" in out
    trained = next(v for k, v in shares.items() if " trained (" in k)
    assert 100 * cli.trainer.callback_metrics["test/wta_lr_consistent"].item() == pytest.approx(trained, abs=1e-4)
    assert [k for k in cli.trainer.callback_metrics if k.startswith("test/")] == ["test/wta_lr_consistent"]
    # `validate`: Lightning's table holds the share alone, not thirteen rows of nan
    cli = main(["validate", *data, "--ckpt_path", "last", "--trainer.accelerator", "cpu"])
    out = capsys.readouterr().out
    assert "val/wta_lr_consistent" in out and "nan" not in out and "val/bad3_all" not in out
