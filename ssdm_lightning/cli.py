"""The ``ssdm`` command: LightningCLI with ``fit``, ``validate``, ``test`` and ``predict``.

Short forms, translated before LightningCLI parses (a value ending in ``.yaml``/``.yml`` keeps its usual
meaning of a config file):

- ``--model NAME`` -> ``--model.net NAME`` (a zoo model);
- ``--strategy NAME`` -> ``--model.strategy NAME`` (a learning strategy; Lightning's distributed strategy
  stays ``--trainer.strategy``);
- ``--data NAME`` -> ``--data <its DataModule class>``.
"""

from __future__ import annotations

import os
import sys
from typing import Sequence

from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.cli import LightningArgumentParser, LightningCLI

import datamodules
import zoo
from datamodules import DATAMODULES, StereoDataModule

from .comparison import WTAComparison
from .module import SSDMModule
from .progress import LinesPerSecond, RunInfo
from .strategies import list_strategies

__all__ = ["main", "expand_short_forms", "SSDMCLI", "ShortFormError"]

SUBCOMMANDS = ("fit", "validate", "test", "predict")
CHECKPOINT_KEYWORDS = ("last", "best", "hpc", "registry")


class ShortFormError(ValueError):
    """A short-form value that names nothing valid."""


def _is_config_value(value: str) -> bool:
    return value.endswith((".yaml", ".yml")) or value.lstrip().startswith(("{", "["))


def _datamodule_class_path(name: str) -> str:
    cls = DATAMODULES[name]
    return f"{cls.__module__}.{cls.__qualname__}"


def _translate(option: str, value: str) -> list[str]:
    if option == "--model":
        if value not in zoo.list_models():
            raise ShortFormError(f"unknown model {value!r} for --model; valid: {', '.join(zoo.list_models())}")
        return ["--model.net", value]
    if option == "--strategy":
        if value not in list_strategies():
            raise ShortFormError(
                f"unknown strategy {value!r} for --strategy; valid: {', '.join(list_strategies())} "
                "(Lightning's distributed strategy is --trainer.strategy)"
            )
        return ["--model.strategy", value]
    if option == "--data":
        if value in DATAMODULES:
            return ["--data", _datamodule_class_path(value)]
        known_classes = {cls.__name__ for cls in DATAMODULES.values()}
        if value in known_classes or "." in value:
            return ["--data", value]  # a class name or class path: LightningCLI's own meaning
        raise ShortFormError(
            f"unknown dataset {value!r} for --data; valid: {', '.join(datamodules.list_datamodules())}"
        )
    raise AssertionError(option)


def expand_short_forms(argv: Sequence[str]) -> list[str]:
    """Translate ``--model NAME``, ``--strategy NAME``, ``--data NAME`` into LightningCLI's keys.

    Raises:
        ShortFormError: a name that is not valid (the message lists the valid ones).
    """
    out: list[str] = []
    args = list(argv)
    k = 0
    while k < len(args):
        arg = args[k]
        option, eq, value = arg.partition("=")
        if option in ("--model", "--strategy", "--data"):
            if not eq:
                if k + 1 >= len(args):
                    raise ShortFormError(f"{option} needs a value")
                value = args[k + 1]
                k += 1
            if _is_config_value(value):
                out += [option, value]
            else:
                out += _translate(option, value)
        else:
            out.append(arg)
        k += 1
    return out


def _check_paths(argv: Sequence[str]) -> None:
    """Fail fast, in one line, on a config file or checkpoint that does not exist."""
    for k, arg in enumerate(argv):
        option, eq, value = arg.partition("=")
        if option in ("--config", "-c", "--ckpt_path"):
            if not eq:
                value = argv[k + 1] if k + 1 < len(argv) else ""
            if option == "--ckpt_path" and value in CHECKPOINT_KEYWORDS:
                continue
            if value and not _is_config_value(value) or option == "--ckpt_path":
                if not os.path.isfile(value):
                    what = "checkpoint" if option == "--ckpt_path" else "config file"
                    raise ShortFormError(f"{what} {value!r} given to {option} does not exist")


def _strip_height(net: str, preset: str) -> int:
    """Training strips are as tall as the metric's receptive field."""
    return zoo.get_model(net, preset=preset).receptive_field


NAMES_HELP = (
    "Short forms: --model NAME ({models}); --strategy NAME ({strategies}) is the learning method, not "
    "Lightning's distributed --trainer.strategy; --data NAME ({data}). A value ending in .yaml is a config file."
)


class SSDMCLI(LightningCLI):
    """LightningCLI with ssdm's run folders, checkpoints and short forms."""

    def add_arguments_to_parser(self, parser: LightningArgumentParser) -> None:
        parser.add_lightning_class_args(ModelCheckpoint, "checkpoint")
        parser.set_defaults({"checkpoint.save_last": True, "checkpoint.filename": "step{step:06d}",
                             "checkpoint.auto_insert_metric_name": False})
        parser.link_arguments(("model.net", "model.preset"), "data.init_args.strip_height", compute_fn=_strip_height)
        parser.description = NAMES_HELP.format(
            models=", ".join(zoo.list_models()),
            strategies=", ".join(list_strategies()),
            data=", ".join(datamodules.list_datamodules()),
        )


def main(args: Sequence[str] | None = None) -> None:
    argv = list(sys.argv[1:] if args is None else args)
    try:
        _check_paths(argv)
        argv = expand_short_forms(argv)
    except ShortFormError as err:
        print(f"ssdm: error: {err}", file=sys.stderr)
        raise SystemExit(2) from None
    SSDMCLI(
        SSDMModule,
        StereoDataModule,
        subclass_mode_data=True,
        seed_everything_default=0,
        trainer_defaults={
            "default_root_dir": "runs",
            "logger": {
                "class_path": "lightning.pytorch.loggers.TensorBoardLogger",
                "init_args": {"save_dir": "runs", "name": "ssdm"},
            },
            "callbacks": [RunInfo(), LinesPerSecond(), WTAComparison()],
        },
        args=argv,
        parser_kwargs={"parser_mode": "omegaconf"} if False else None,
    )


if __name__ == "__main__":  # pragma: no cover
    main()
