"""The ``ssdm`` command's short forms, translated before LightningCLI parses, and the paths checked first.

A value ending in ``.yaml``/``.yml`` (or an inline ``{...}``) keeps its usual meaning of a config:

- ``--model NAME`` -> ``--model.net NAME`` (a zoo model);
- ``--strategy NAME`` -> ``--model.strategy <its class path>`` (a learning strategy, whose arguments then
  follow as ``--model.strategy.margin 0.3``; Lightning's distributed strategy stays ``--trainer.strategy``);
- ``--data NAME`` -> ``--data <its DataModule class>``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import datamodules
import zoo
from datamodules import DATAMODULES
from ssdm_lightning.cli.config_files import describe_shipped
from ssdm_lightning.cli.parser_errors import ShortFormError
from ssdm_lightning.outputs.writers import FORMATS
from ssdm_lightning.strategies import STRATEGIES, list_strategies, strategy_class_path

__all__ = ["ShortFormError", "expand_short_forms", "check_paths", "CHECKPOINT_KEYWORDS"]

CHECKPOINT_KEYWORDS = ("last", "best", "hpc", "registry")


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
        # the class, not the name: `--model.strategy.margin 0.3` may follow (a name takes no arguments)
        return ["--model.strategy", strategy_class_path(STRATEGIES[value])]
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
    data_options: list[str] = []  # `--data.KEY VALUE` seen before a `--data NAME`: applied after it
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
                # a strategy file holds the strategy's class_path / init_args (configs/strategy/*.yaml)
                out += ["--model.strategy" if option == "--strategy" else option, value]
            else:
                out += _translate(option, value)
            if option == "--data":
                # jsonargparse refuses (or drops) a key given before the class it belongs to is chosen;
                # a user writing `--data.root DIR --data stereo_folder` means stereo_folder's root
                out += data_options
                data_options = []
        elif option.startswith("--data.") and "--data" in _options_after(args, k):
            data_options.append(arg)
            if not eq and k + 1 < len(args):
                data_options.append(args[k + 1])
                k += 1
        else:
            out.append(arg)
        k += 1
    return out


def _options_after(args: Sequence[str], k: int) -> set[str]:
    """The option names (before any ``=``) in ``args[k + 1:]``."""
    return {a.partition("=")[0] for a in args[k + 1 :] if a.startswith("--")}


def check_paths(argv: Sequence[str]) -> None:
    """Fail fast, in one line, on a config file or checkpoint that does not exist, or an unknown output format."""
    for k, arg in enumerate(argv):
        option, eq, value = arg.partition("=")
        if option not in ("--config", "-c", "--ckpt_path", "--output_format"):
            continue
        if not eq:
            value = argv[k + 1] if k + 1 < len(argv) else ""
        if option == "--output_format":
            if value not in FORMATS:
                raise ShortFormError(f"unknown --output_format {value!r}; valid: {', '.join(FORMATS)}")
        elif option == "--ckpt_path":
            if value not in CHECKPOINT_KEYWORDS and os.path.isdir(value):
                raise ShortFormError(
                    f"--ckpt_path {value!r} is a folder, not a checkpoint file (e.g. "
                    f"{os.path.join(value, 'checkpoints', 'last.ckpt')}, or --ckpt_path last)"
                )
            if value not in CHECKPOINT_KEYWORDS and not os.path.isfile(value):
                raise ShortFormError(f"checkpoint {value!r} given to --ckpt_path does not exist")
        elif os.path.isdir(value):
            raise ShortFormError(f"{option} {value!r} is a folder, not a config file")
        elif not value.lstrip().startswith(("{", "[")) and not os.path.isfile(value):
            raise ShortFormError(
                f"config file {value!r} given to {option} does not exist (shipped configs by name: "
                f"{describe_shipped()})"
            )
