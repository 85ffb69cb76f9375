"""Weights for inference, read without Lightning's training stack: a checkpoint file read safely
(:func:`load_checkpoint`: ``weights_only``, and every class path its hyper-parameters name checked against
ssdm's registries before anything imports it) and the trained metric in it (:func:`metric_from_checkpoint`).

:mod:`ssdm_lightning.training.checkpoint` writes the files and re-exports what is here.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch

import zoo

__all__ = ["CheckpointError", "load_checkpoint", "check_saved_classes", "known_class_paths", "metric_from_checkpoint"]


class CheckpointError(ValueError):
    """A checkpoint file that cannot be used: truncated, corrupt, not a checkpoint, or holding code."""


def load_checkpoint(path: str | os.PathLike, map_location: Any = "cpu") -> dict:
    """A checkpoint's dict, read with ``weights_only=True``.

    Raises:
        FileNotFoundError: ``path`` does not exist.
        CheckpointError: one line naming ``path``: refused (it holds objects other than tensors and plain
            values, which could run code), or not readable (empty, truncated, corrupt, not a dict).
    """
    path = Path(path)
    if path.is_dir():
        raise CheckpointError(f"checkpoint {str(path)!r} is a folder, not a checkpoint file (e.g. its last.ckpt)")
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {str(path)!r} does not exist")
    size = path.stat().st_size
    if size == 0:
        raise CheckpointError(f"checkpoint {str(path)!r} is empty (0 bytes): an interrupted copy?")
    try:
        with warnings.catch_warnings():  # torch warns about pickle protocols on stderr: the error says it all
            warnings.simplefilter("ignore")
            state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as error:  # any failure to read a user's file is the file's fault, said in one line
        if "unsupported global" in str(error).lower():  # a pickled callable: what a crafted file runs
            raise CheckpointError(
                f"checkpoint {str(path)!r} refused: it holds objects other than tensors and plain values "
                "(loading it could run code); only checkpoints written by ssdm are read"
            ) from None
        reason = (str(error).strip().splitlines() or [type(error).__name__])[0][:120]
        raise CheckpointError(
            f"checkpoint {str(path)!r} ({size} bytes) is not readable: truncated or corrupt ({reason})"
        ) from None
    if not isinstance(state, dict) or "state_dict" not in state:
        raise CheckpointError(f"checkpoint {str(path)!r} is not an ssdm checkpoint (no state_dict)")
    check_saved_classes(state.get("hyper_parameters"), path)
    return state


# what Lightning's load_from_checkpoint imports to rebuild a module saved by LightningCLI
_INSTANTIATOR = "lightning.pytorch.cli.instantiate_module"


# LightningCLI's subclass mode saves the module's path; the last is the path before the sub-packages, in every
# checkpoint written before 0.1.0's layout
_MODULE_PATHS = (
    "ssdm_lightning.SSDMModule",
    "ssdm_lightning.training.module.SSDMModule",
    "ssdm_lightning.module.SSDMModule",
)


def known_class_paths(datamodules: bool = True) -> dict[str, str]:
    """Every spelling of a class of ssdm's own registries (zoo metrics, learning strategies, datamodules, and
    the module itself) that a checkpoint may name (``zoo.MCCNNFst``, ``zoo.mccnn.MCCNNFst``, ``MCCNNFst``), to
    the class's full path. Resolving a saved name against it imports none of the names; ``datamodules=False``
    leaves the datamodules (and so Lightning) unimported, which a metric's hyper-parameters never name."""
    from ssdm_lightning import strategies

    registries = [(zoo.MODELS, "zoo"), (strategies.STRATEGIES, strategies.__name__)]
    if datamodules:
        import datamodules as data

        registries.append((data.DATAMODULES, "datamodules"))
    known: dict[str, str] = {}
    for registry, package in registries:
        for cls in registry.values():
            full = f"{cls.__module__}.{cls.__qualname__}"
            for spelling in (f"{package}.{cls.__qualname__}", full, cls.__qualname__):
                known[spelling] = full
    known.update(dict.fromkeys(_MODULE_PATHS, "ssdm_lightning.training.module.SSDMModule"))
    return known


def _saved_names(value: Any, where: str) -> Iterator[tuple[str, Any]]:
    """``(key path, value)`` of every class path (``class_path``, ``_class_path``) and ``_instantiator`` in
    saved hyper-parameters, nested dicts and lists included."""
    if isinstance(value, dict):
        for key, item in value.items():
            at = f"{where}.{key}" if where else str(key)
            if key in ("class_path", "_class_path", "_instantiator"):
                yield at, item
            else:
                yield from _saved_names(item, at)
    elif isinstance(value, (list, tuple)):
        for k, item in enumerate(value):
            yield from _saved_names(item, f"{where}[{k}]")


def check_saved_classes(hyper_parameters: Any, path: str | os.PathLike) -> None:
    """Refuse saved hyper-parameters that name a class outside ssdm's registries, before anything imports it.

    A checkpoint read with ``weights_only`` holds no code, but its hyper-parameters name classes
    (``net.class_path``, ``strategy.class_path``) that the CLI's parser and :func:`zoo.build_metric` would
    import: a downloaded file must not choose what Python imports (``evil.Anything`` runs ``evil.py``). Only
    the spellings of :func:`known_class_paths` pass; the check imports nothing.

    Raises:
        CheckpointError: one line naming the file, the key and the class.
    """
    if hyper_parameters is None:
        return
    if not isinstance(hyper_parameters, dict):
        raise CheckpointError(f"checkpoint {str(path)!r} is not an ssdm checkpoint (hyper_parameters is not a dict)")
    # the registries without the datamodules first; with them (which imports Lightning) only for a name not there
    known: dict[str, str] | None = None
    with_datamodules = False
    for at, name in _saved_names(hyper_parameters, ""):
        if at.rpartition(".")[2] == "_instantiator":
            if name == _INSTANTIATOR:
                continue
        elif isinstance(name, str):
            known = known_class_paths(datamodules=False) if known is None else known
            if name not in known and not with_datamodules:
                known, with_datamodules = known_class_paths(), True
            if name in known:
                continue
        raise CheckpointError(
            f"checkpoint {str(path)!r} refused: its hyper-parameter {at} names {name!r}, not a class of ssdm's "
            "(zoo, ssdm_lightning.strategies, datamodules); a checkpoint never chooses what is imported"
        )
    preset = hyper_parameters.get("preset")
    if preset is not None and not isinstance(preset, str):
        raise CheckpointError(
            f"checkpoint {str(path)!r} is not an ssdm checkpoint: its preset is {type(preset).__name__} "
            f"{preset!r}, not a name (kitti, middlebury)"
        )


def metric_from_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> zoo.StereoMetric:
    """The trained zoo metric of an ``ssdm fit`` checkpoint, in eval mode, without Lightning's loop.

    The file is read with ``weights_only=True`` (:func:`load_checkpoint`): a checkpoint holding code is
    refused with a :class:`CheckpointError`.
    """
    state = load_checkpoint(path, map_location=map_location)
    hp = state["hyper_parameters"]
    metric = zoo.build_metric(hp["net"], hp["preset"])
    prefix = "metric."
    metric.load_state_dict({k[len(prefix) :]: v for k, v in state["state_dict"].items() if k.startswith(prefix)})
    return metric.eval()
