"""The ssdm command: short forms, their errors, help, and every YAML in configs/."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

import zoo
from ssdm_lightning.cli.command import ShortFormError, build_cli, expand_short_forms, main
from ssdm_lightning.strategies import list_strategies

REPO = Path(__file__).resolve().parents[3]


def test_short_forms_translate_to_config_keys():
    argv = [
        "fit",
        "--model",
        "mccnn_fst",
        "--strategy=contrastive_dp",
        "--data",
        "motorcycle",
        "--trainer.max_steps",
        "3",
    ]
    assert expand_short_forms(argv) == [
        "fit",
        "--model.net",
        "mccnn_fst",
        "--model.strategy",
        "ssdm_lightning.strategies.ContrastiveDP",
        "--data",
        "datamodules.motorcycle.MotorcycleDataModule",
        "--trainer.max_steps",
        "3",
    ]


def test_data_keys_before_the_data_name_apply_to_it():
    # `--data.root DIR --data stereo_folder`: jsonargparse would refuse root for the default class
    assert expand_short_forms(
        ["fit", "--data.root", "d", "--data.left=*.png", "--data", "stereo_folder", "--x", "1"]
    ) == [
        "fit",
        "--data",
        "datamodules.folder.StereoFolderDataModule",
        "--data.root",
        "d",
        "--data.left=*.png",
        "--x",
        "1",
    ]
    # after the name they stay where they are
    assert expand_short_forms(["--data", "motorcycle", "--data.seed", "3"])[2:] == ["--data.seed", "3"]


def test_data_root_before_data_name_reaches_the_datamodule(capsys, monkeypatch):
    monkeypatch.chdir(REPO)
    with pytest.raises(SystemExit) as exit_info:
        main(["fit", "--data.root", "/no/such/pairs", "--data", "stereo_folder", "--print_config"])
    assert exit_info.value.code == 0
    assert "root: /no/such/pairs" in capsys.readouterr().out


@pytest.mark.parametrize(
    "name, max_disparity, multiview",
    [("kitti2012", 228, False), ("kitti2015", 230, False), ("kitti2012_ext", 228, True), ("kitti2015_ext", 230, True)],
)
def test_kitti_names_print_their_own_defaults(name, max_disparity, multiview, capsys, monkeypatch):
    # one KittiDataModule behind the four names; each config still shows its range and multi-view default
    monkeypatch.chdir(REPO)
    with pytest.raises(SystemExit) as exit_info:
        main(["fit", "--data", name, "--data.root", "/k", "--print_config"])
    assert exit_info.value.code == 0
    data = yaml.safe_load(capsys.readouterr().out)["data"]["init_args"]
    assert (data["max_disparity"], data["use_multiview"], data["root"]) == (max_disparity, multiview, "/k")
    assert "release" not in data and {"use_test_images", "val_names", "num_val", "seed", "pairs_per_batch"} <= set(data)


def test_yaml_values_keep_lightning_meaning():
    argv = ["fit", "--model", "configs/model/x.yaml", "--data=d.yml"]
    assert expand_short_forms(argv) == ["fit", "--model", "configs/model/x.yaml", "--data", "d.yml"]


def test_trainer_strategy_is_untouched():
    argv = ["fit", "--trainer.strategy", "ddp"]
    assert expand_short_forms(argv) == argv


@pytest.mark.parametrize(
    "option, valid",
    [("--model", zoo.list_models), ("--strategy", list_strategies), ("--data", lambda: ["motorcycle"])],
)
def test_unknown_name_lists_valid_ones(option, valid):
    with pytest.raises(ShortFormError) as err:
        expand_short_forms(["fit", option, "no_such_name"])
    message = str(err.value)
    assert "no_such_name" in message
    for name in valid():
        assert name in message


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["fit", "--model", "no_such_net"], "unknown model 'no_such_net'"),
        (["fit", "--strategy", "nope"], "unknown strategy 'nope'"),
        (["fit", "--data", "nope"], "unknown dataset 'nope'"),
        (["fit", "--config", "no/such/config.yaml"], "config file 'no/such/config.yaml'"),
        (["test", "--config", "configs/demo.yaml", "--ckpt_path", "missing.ckpt"], "checkpoint 'missing.ckpt'"),
        # values jsonargparse refuses: one line naming the key, not its 90-line usage and nested report
        (
            ["fit", "--data", "motorcycle", "--trainer.max_steps", "abc"],
            "--trainer.max_steps: Expected a <class 'int'>",
        ),
        (["fit", "--data", "motorcycle", "--model.lr", "x"], "--model.lr: Expected a <class 'float'>"),
        (
            ["fit", "--data", "motorcycle", "--data.bogus", "3"],
            "--data.bogus: not an argument of MotorcycleDataModule; valid: max_disparity, strip_height, lines_per_batch",
        ),
        (["fit", "--data", "motorcycle", "--trainer.max_stepz", "3"], "unrecognized arguments: --trainer.max_stepz"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv, needle, capsys, monkeypatch):
    monkeypatch.chdir(REPO)
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert needle in err
    assert len(err.splitlines()) == 1
    assert "Traceback" not in err


def test_fit_help_lists_valid_names(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["fit", "--help"])
    assert exit_info.value.code == 0
    out = " ".join(capsys.readouterr().out.split())
    for name in zoo.list_models() + list_strategies() + ["motorcycle"]:
        assert name in out
    assert "--trainer.strategy" in out


def _configs(folder: str) -> list[Path]:
    return sorted((REPO / "configs" / folder).glob("*.yaml"))


@pytest.mark.parametrize(
    "path", sorted((REPO / "configs").glob("*.yaml")) + _configs("experiments"), ids=lambda p: p.name
)
def test_full_configs_parse(path, capsys, monkeypatch):
    monkeypatch.chdir(REPO)
    with pytest.raises(SystemExit) as exit_info:
        main(["fit", "--config", str(path), "--print_config"])
    assert exit_info.value.code == 0
    assert "model:" in capsys.readouterr().out


@pytest.mark.parametrize("path", _configs("strategy"), ids=lambda p: p.name)
def test_strategy_file_sets_the_strategy_and_its_arguments(path, capsys, monkeypatch):
    import yaml

    monkeypatch.chdir(REPO)
    with pytest.raises(SystemExit) as exit_info:
        main(["fit", "--config", "configs/demo.yaml", "--strategy", str(path), "--print_config"])
    assert exit_info.value.code == 0
    printed = yaml.safe_load(capsys.readouterr().out)["model"]["strategy"]
    spec = yaml.safe_load(path.read_text())
    assert printed["class_path"] == spec["class_path"]
    assert {k: printed["init_args"][k] for k in spec["init_args"]} == spec["init_args"]


def test_strategy_arguments_follow_the_short_name(capsys, monkeypatch):
    import yaml

    monkeypatch.chdir(REPO)
    with pytest.raises(SystemExit):
        main(
            [
                "fit",
                "--config",
                "configs/demo.yaml",
                "--strategy",
                "mil",
                "--model.strategy.margin",
                "0.3",
                "--print_config",
            ]
        )
    assert yaml.safe_load(capsys.readouterr().out)["model"]["strategy"] == {
        "class_path": "ssdm_lightning.strategies.MIL",
        "init_args": {"margin": 0.3},
    }


@pytest.mark.parametrize(
    "group, path",
    [("--model", p) for p in _configs("model")] + [("--data", p) for p in _configs("data")],
    ids=lambda v: v if isinstance(v, str) else v.name,
)
def test_model_and_data_fragments_parse(group, path, capsys, monkeypatch):
    monkeypatch.chdir(REPO)
    with pytest.raises(SystemExit) as exit_info:
        main(["fit", "--config", "configs/demo.yaml", group, str(path), "--print_config"])
    assert exit_info.value.code == 0


@pytest.mark.parametrize("preset, height", [("kitti", 9), ("middlebury", 11)])
def test_strip_height_follows_receptive_field(preset, height, monkeypatch):
    monkeypatch.chdir(REPO)
    cli = build_cli(["--config", "configs/demo.yaml", "--model.preset", preset, "--trainer.logger", "false"], run=False)
    assert cli.datamodule.strip_height == height == cli.model.metric.receptive_field


@pytest.mark.parametrize(
    "argv, needle, code",
    [
        (["fit", "--model", "ad", "--data", "synthetic", "--trainer.logger", "false"], "no parameters to train", 1),
        (
            ["fit", "--data", "kitti2015", "--data.root", "/no/such/kitti", "--trainer.logger", "false"],
            "/no/such/kitti",
            1,
        ),
        (["fit", "--config", "configs/demo.yaml", "--model.lr", "fast"], "lr", 2),
        (["fit", "--config", "configs/demo.yaml", "--model.no_such_key", "1"], "no_such_key", 2),
    ],
)
def test_bad_configuration_fails_before_work(argv, needle, code, capsys, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    argv = [str(REPO / a) if a.startswith("configs/") else a for a in argv]
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == code
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err


def test_checkpoint_of_another_architecture(tmp_path, monkeypatch):
    import lightning as L
    import torch

    from datamodules import SyntheticDataModule
    from ssdm_lightning.training.module import CheckpointMismatchError, SSDMModule

    monkeypatch.chdir(tmp_path)
    ckpt = tmp_path / "l2.ckpt"
    module = SSDMModule(net="l2_embedding")
    torch.save(
        {
            "state_dict": module.state_dict(),
            "hyper_parameters": dict(module.hparams),
            "pytorch-lightning_version": "2.6.0",
        },
        ckpt,
    )
    # the CLI takes the architecture from the checkpoint's hyper-parameters
    cli = main(
        [
            "test",
            "--model",
            "mccnn_fst",
            "--data",
            "synthetic",
            "--ckpt_path",
            str(ckpt),
            "--trainer.logger",
            "false",
            "--trainer.enable_progress_bar",
            "false",
        ]
    )
    assert cli.model.hparams.net == "l2_embedding"
    # the Python API refuses to load it into another architecture, before touching any weight
    trainer = L.Trainer(logger=False, enable_progress_bar=False, enable_model_summary=False)
    with pytest.raises(CheckpointMismatchError, match="net='l2_embedding'"):
        trainer.test(SSDMModule(net="mccnn_fst"), SyntheticDataModule(), ckpt_path=str(ckpt))
