"""A network injected with its own settings (``--model.net MCCNNFst --model.net.num_layers 3``): built as
asked, kept in the checkpoint as plain ``class_path`` / ``init_args``, restored from it; the preset's model
keeps its short name everywhere (configs, checkpoints, tables)."""

from __future__ import annotations

import pytest
import torch

import zoo
from ssdm_lightning.cli.command import build_cli, expand_short_forms, main
from ssdm_lightning.training.checkpoint import load_checkpoint
from ssdm_lightning.training.module import ConfigurationError, SSDMModule, metric_from_checkpoint


@pytest.mark.parametrize("name", zoo.list_models())
@pytest.mark.parametrize("preset", ["kitti", "middlebury"])
def test_the_presets_model_is_kept_by_its_name_and_others_by_class_path(name, preset):
    assert zoo.metric_spec(zoo.get_model(name, preset=preset)) == name
    config = zoo.metric_config(zoo.get_model(name, preset=preset))
    assert zoo.metric_config(zoo.build_metric(config)) == config  # a round trip


def test_an_injected_net_builds_as_asked_and_its_checkpoint_restores_it(tmp_path, monkeypatch, quick_args):
    monkeypatch.chdir(tmp_path)
    main(
        [
            "fit",
            *quick_args(),
            "--model.net",
            "MCCNNFst",
            "--model.net.num_layers",
            "3",
            "--model.net.features",
            "16",
            "--trainer.max_steps",
            "2",
        ]
    )
    (last,) = tmp_path.glob("runs/ssdm/version_0/checkpoints/last.ckpt")
    net = load_checkpoint(last)["hyper_parameters"]["net"]
    assert net == {
        "class_path": "zoo.MCCNNFst",
        "init_args": {
            "preset": "kitti",
            "features": 16,
            "num_layers": 3,
            "in_channels": 1,
            "skip_layer": 0,
            "skip_features": 32,
            "pool_radius": 0,
            "pool_gamma_color": 0.2,
            "pool_gamma_distance": 17.5,
            "guide_gamma": 0.0,
        },
    }
    metric = metric_from_checkpoint(last)
    assert metric.receptive_field == 7 and metric.tower.convs[0].out_channels == 16
    # the training strips follow the injected net's receptive field (7 rows, not the preset's 9)
    cli = build_cli(
        expand_short_forms(
            [*quick_args(), "--model.net", "MCCNNFst", "--model.net.num_layers", "3", "--trainer.logger", "false"]
        ),
        run=False,
    )
    assert cli.datamodule.strip_height == 7 == cli.model.metric.receptive_field
    # a later run with the default --model.net takes the checkpoint's architecture, in one line
    main(["test", *quick_args(), "--ckpt_path", str(last)])
    assert SSDMModule.load_from_checkpoint(last).metric.receptive_field == 7


def test_an_injected_net_with_another_preset_than_the_module_is_refused():
    with pytest.raises(ConfigurationError, match="has preset 'middlebury' but model.preset is 'kitti'"):
        SSDMModule(net=zoo.MCCNNFst(preset="middlebury"))
    module = SSDMModule(net=zoo.MCCNNFst(preset="middlebury"), preset="middlebury")
    assert module.hparams.net == "mccnn_fst" and module.net_name == "mccnn_fst"


def test_an_injected_net_is_the_module_metric_with_its_weights():
    metric = zoo.MCCNNFst(num_layers=2)
    torch.nn.init.constant_(metric.tower.convs[0].weight, 0.5)
    module = SSDMModule(net=metric)
    assert module.metric is metric and module.hparams.net["init_args"]["num_layers"] == 2


def test_guided_pretrained_weights_train_and_resume_by_their_model_name(tmp_path, monkeypatch, quick_args):
    # --model.pretrained mccnn_fst_mb_guided gives the net by name (mccnn_fst_skip): the module builds it guided,
    # and the same command with --ckpt_path last resumes it (the checkpoint's net is the guided class config)
    monkeypatch.chdir(tmp_path)
    args = ["fit", *quick_args(), "--model.pretrained", "mccnn_fst_mb_guided"]
    main([*args, "--trainer.max_steps", "1"])
    cli = main([*args, "--trainer.max_steps", "2", "--ckpt_path", "last"])
    assert cli.trainer.global_step == 2 and cli.model.metric.tower.guide_gamma == 1.0
    (last,) = tmp_path.glob("runs/ssdm/version_1/checkpoints/last.ckpt")
    assert metric_from_checkpoint(last).tower.guide_gamma == 1.0
