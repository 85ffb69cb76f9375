"""A checkpoint keeps its strategy as plain ``class_path`` / ``init_args``, and one written before strategies
were objects (``strategy: "contrastive_dp"`` beside ``margin``, ``suppression_radius``... in its
hyper-parameters) still resumes, tests and loads."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from ssdm_lightning.cli.command import main
from ssdm_lightning.strategies import MIL, ContrastiveDP
from ssdm_lightning.training.checkpoint import load_checkpoint
from ssdm_lightning.training.module import SSDMModule

# the hyper-parameters of a 0.1.0 checkpoint: the strategy a name, its arguments the module's
OLD_HPARAMS = {
    "net": "mccnn_fst",
    "preset": "kitti",
    "strategy": "contrastive_dp",
    "margin": 0.2,
    "suppression_radius": 2,
    "occlusion_length": 1,
    "positive_offset": 1.0,
    "negative_low": 4.0,
    "negative_high": 10.0,
    "lr": 0.001,
    "wta_threshold": 3.0,
    "pipeline": None,
    "pipeline_in_validation": False,
    "keep_cost_volume": False,
    "pretrained": None,
}


def _last(root: Path) -> Path:
    return max(root.glob("runs/ssdm/version_*/checkpoints/last.ckpt"), key=lambda p: p.stat().st_mtime)


@pytest.fixture(scope="module")
def trained(tmp_path_factory, quick_args) -> Path:
    root = tmp_path_factory.mktemp("fit")
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(root)
        main(["fit", *quick_args(), "--strategy", "mil", "--model.strategy.margin", "0.3", "--trainer.max_steps", "2"])
    return _last(root)


def test_checkpoint_holds_the_strategy_as_plain_values(trained):
    hparams = load_checkpoint(trained)["hyper_parameters"]  # weights_only: plain values or it would refuse
    assert hparams["strategy"] == {"class_path": "ssdm_lightning.strategies.MIL", "init_args": {"margin": 0.3}}
    assert "margin" not in hparams
    module = SSDMModule.load_from_checkpoint(trained)
    assert isinstance(module.strategy, MIL) and module.strategy.margin == 0.3


def test_checkpoint_of_0_1_0_resumes_tests_and_loads(trained, tmp_path, monkeypatch, capsys, quick_args):
    state = torch.load(trained, map_location="cpu", weights_only=True)
    state["hyper_parameters"] = dict(OLD_HPARAMS)
    old = tmp_path / "old.ckpt"
    torch.save(state, old)
    monkeypatch.chdir(tmp_path)
    main(["fit", *quick_args(), "--trainer.max_steps", "3", "--ckpt_path", str(old)])
    assert load_checkpoint(_last(tmp_path))["global_step"] == 3
    main(["test", *quick_args(), "--ckpt_path", str(old)])
    assert "wta_error" in capsys.readouterr().out
    module = SSDMModule.load_from_checkpoint(old)  # Lightning passes only the arguments __init__ takes
    assert isinstance(module.strategy, ContrastiveDP)
    torch.testing.assert_close(
        module.metric.state_dict(),
        {k[len("metric.") :]: v for k, v in state["state_dict"].items() if k.startswith("metric.")},
    )
