"""The YAML configs shipped with ssdm, found by name: ``ssdm fit --config demo`` (or ``configs/demo.yaml``,
``experiments/kitti2012_mil``) works in a checkout, an editable install and a plain ``pip install .``.

The wheel carries ``configs/`` as ``ssdm_lightning/configs/`` (``pyproject.toml`` maps the folder); a checkout
keeps it at the repository root, beside ``ssdm_lightning/``. A path that exists is always used as given.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

__all__ = ["config_roots", "shipped_configs", "describe_shipped", "resolve_config", "resolve_config_args"]

_PACKAGE = Path(__file__).resolve().parent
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
    """Every ``--config`` / ``-c`` value of ``argv`` through :func:`resolve_config`."""
    out = list(argv)
    for k, arg in enumerate(out):
        option, eq, value = arg.partition("=")
        if option not in _CONFIG_OPTIONS:
            continue
        if eq:
            out[k] = f"{option}={resolve_config(value)}"
        elif k + 1 < len(out):
            out[k + 1] = resolve_config(out[k + 1])
    return out
