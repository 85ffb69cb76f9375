"""The YAML configs shipped with ssdm, found by name: ``ssdm fit --config demo`` (or ``configs/demo.yaml``,
``experiments/kitti2012_mil``) works in a checkout, an editable install and a plain ``pip install .``.

The wheel carries ``configs/`` as ``ssdm_lightning/configs/`` (``pyproject.toml`` maps the folder); a checkout
keeps it at the repository root, beside ``ssdm_lightning/``. A path that exists is always used as given.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ssdm_lightning.cli.parser_errors import ShortFormError

__all__ = [
    "config_roots",
    "shipped_configs",
    "describe_shipped",
    "resolve_config",
    "resolve_config_args",
    "check_config",
]

_PACKAGE = Path(__file__).resolve().parents[1]  # ssdm_lightning/, above cli/
_CONFIG_OPTIONS = ("--config", "-c")


def config_roots() -> list[Path]:
    """Folders holding shipped configs: the installed package's, then the checkout's."""
    return [root for root in (_PACKAGE / "configs", _PACKAGE.parent / "configs") if root.is_dir()]


def shipped_configs() -> list[str]:
    """Names of the shipped configs (``"demo"``, ``"experiments/kitti2012_mil"``...), sorted."""
    names = set()
    for root in config_roots():
        names.update(p.relative_to(root).with_suffix("").as_posix() for p in root.rglob("*.yaml"))
    return sorted(names)


def describe_shipped() -> str:
    """The shipped configs in a few words: ``"data/*, demo, experiments/*, model/*, ..."``."""
    groups = sorted({name.split("/")[0] + ("/*" if "/" in name else "") for name in shipped_configs()})
    return ", ".join(groups) or "none found"


def resolve_config(value: str) -> str:
    """``value`` when it is an existing file (or inline YAML), else the shipped config it names (``demo``,
    ``demo.yaml``, ``configs/demo.yaml``), else ``value`` unchanged (the caller reports it missing)."""
    if os.path.isfile(value) or value.lstrip().startswith(("{", "[")):
        return value
    name = value.replace("\\", "/")
    if name.startswith("configs/"):
        name = name[len("configs/") :]
    if not name.endswith((".yaml", ".yml")):
        name += ".yaml"
    for root in config_roots():
        candidate = root / name
        if candidate.is_file():
            return str(candidate)
    return value


def resolve_config_args(argv: Sequence[str]) -> list[str]:
    """Every ``--config`` / ``-c`` value of ``argv`` through :func:`resolve_config`, then checked
    (:func:`check_config`); an option given before a config that sets it too gets a warning line."""
    out = list(argv)
    for k, arg in enumerate(out):
        option, eq, value = arg.partition("=")
        if option not in _CONFIG_OPTIONS:
            continue
        if eq:
            out[k] = f"{option}={resolve_config(value)}"
            path = out[k].partition("=")[2]
        elif k + 1 < len(out):
            out[k + 1] = path = resolve_config(out[k + 1])
        else:
            continue
        values = check_config(path)
        if values is not None:
            _warn_overridden(out[:k], path, values)
    return out


# the top-level keys of a whole config (LightningCLI's groups and options), as opposed to one group's fragment
_GROUPS = {
    "model",
    "data",
    "trainer",
    "seed_everything",
    "ckpt_path",
    "optimizer",
    "lr_scheduler",
    "checkpoint",
    "similarity_logger",
    "config",
}


def _load_yaml(path: str) -> Any:
    import yaml

    try:
        with open(path) as f:
            return yaml.safe_load(f)
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return ...  # jsonargparse reports what it cannot read


def check_config(path: str) -> dict | None:
    """A config file's mapping, or None where it is not a readable YAML file (jsonargparse reports it then).

    Raises:
        ShortFormError: the file is empty (jsonargparse said "Unexpected config:"), or it is one group's
            fragment, ``class_path`` / ``init_args`` of a datamodule, strategy or net, or a model group's
            keys (it said "does not accept option 'init_args.height'"): naming the option it belongs to.
    """
    if not os.path.isfile(path):
        return None
    values = _load_yaml(path)
    if values is ...:
        return None
    if values is None or values == {}:
        raise ShortFormError(
            f"--config {path}: the file is empty; a config is a YAML mapping of groups "
            "(model:, data:, trainer: ...), see configs/demo.yaml"
        )
    if not isinstance(values, dict):
        return None
    if "class_path" in values and not set(values) & _GROUPS:
        target = str(values["class_path"])
        option = (
            "--data"
            if target.startswith("datamodules")
            else "--strategy"
            if ".strategies" in target
            else "--model.net"
            if target.startswith("zoo")
            else None
        )
        if option is not None:
            what = {"--data": "a data", "--strategy": "a strategy", "--model.net": "a network"}[option]
            raise ShortFormError(
                f"--config {path} is {what} config ({target}), not a whole config: pass it as {option} {path}"
            )
    if not set(values) & _GROUPS and set(values) <= set(_model_arguments()):
        raise ShortFormError(
            f"--config {path} is a model config (its keys are the model's: "
            f"{', '.join(sorted(values))}), not a whole config: pass it as --model {path}"
        )
    return values


def _model_arguments() -> list[str]:
    import inspect

    from ssdm_lightning.training.module import SSDMModule

    return [name for name in inspect.signature(SSDMModule.__init__).parameters if name != "self"]


def _setting(values: dict, key: str) -> Any:
    """The value ``values`` (a config) gives the dotted ``key`` (``data.max_disparity``, through ``init_args``
    where a group holds a class), or ``...`` where it sets none."""
    node: Any = values
    for part in key.split("."):
        if isinstance(node, dict) and part not in node and isinstance(node.get("init_args"), dict):
            node = node["init_args"]
        if not isinstance(node, dict) or part not in node:
            return ...
        node = node[part]
    return node


def _warn_overridden(before: Sequence[str], path: str, values: dict) -> None:
    """A warning line for each ``--key value`` given before ``--config path`` that the file sets too:
    LightningCLI applies arguments in order, so the file's value wins (a silent surprise otherwise)."""
    import sys

    for k, arg in enumerate(before):
        option, eq, value = arg.partition("=")
        if not option.startswith("--") or option in _CONFIG_OPTIONS:
            continue
        if not eq:
            if k + 1 >= len(before) or before[k + 1].startswith("--"):
                continue
            value = before[k + 1]
        saved = _setting(values, option[2:])
        if saved is not ... and str(saved) != value:
            print(
                f"[ssdm] warning: {option} {value} is replaced by {path}'s {option[2:]}: {saved} (arguments apply "
                f"in order: give {option} after --config to keep it)",
                file=sys.stderr,
            )
