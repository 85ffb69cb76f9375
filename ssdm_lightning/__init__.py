"""ssdm's Lightning side, by role: ``training`` (the LightningModule, checkpoints, schedule, progress),
``strategies`` (the learning strategies, as loss objects), ``inference`` (a pair to its disparity map, the one
call :func:`disparity`), ``pipeline`` (MC-CNN's post-processing), ``evaluation`` (error rates, tables),
``outputs`` (writers, depth and point clouds, export), ``system`` (CPU, precision, threads) and ``cli`` (the
``ssdm`` command).

Builds on ``zoo`` (networks) and ``datamodules`` (data), which never import it. Submodules are imported on
use, so ``import ssdm_lightning`` stays light; ``ssdm_lightning.disparity(left, right)`` (one call from a pair
to its disparity map, :func:`ssdm_lightning.inference.disparity`) imports what it needs when first used.
"""

from __future__ import annotations

from importlib import metadata
from typing import Any

__all__ = ["__version__", "disparity"]

from ._moved import install as _install_moved_paths

_install_moved_paths()  # ssdm_lightning.module & co., the paths before the sub-packages, still import

try:
    __version__ = metadata.version("ssdm")
except metadata.PackageNotFoundError:  # a source tree on sys.path, not installed
    __version__ = "0+unknown"


def __getattr__(name: str) -> Any:
    if name == "disparity":
        from .inference import disparity

        return disparity
    raise AttributeError(f"module 'ssdm_lightning' has no attribute {name!r}")
