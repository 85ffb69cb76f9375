"""The module paths of ssdm_lightning before its sub-packages (0.1.0) still import, as the modules they became.

Checkpoints, configs and users' scripts written before the move name classes by those paths
(``ssdm_lightning.module.SSDMModule`` in every checkpoint's ``_class_path``), so ``import ssdm_lightning.module``
gives the very module object of ``ssdm_lightning.training.module``: the same classes, nothing imported twice.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
from types import ModuleType

# old path -> new path
MOVED = {
    "ssdm_lightning.cli_predict": "ssdm_lightning.cli.predict",
    "ssdm_lightning.short_forms": "ssdm_lightning.cli.short_forms",
    "ssdm_lightning.parser_errors": "ssdm_lightning.cli.parser_errors",
    "ssdm_lightning.config_files": "ssdm_lightning.cli.config_files",
    "ssdm_lightning.module": "ssdm_lightning.training.module",
    "ssdm_lightning.checkpoint": "ssdm_lightning.training.checkpoint",
    "ssdm_lightning.interrupts": "ssdm_lightning.training.interrupts",
    "ssdm_lightning.schedule": "ssdm_lightning.training.schedule",
    "ssdm_lightning.progress": "ssdm_lightning.training.progress",
    "ssdm_lightning.comparison": "ssdm_lightning.training.comparison",
    "ssdm_lightning.callbacks": "ssdm_lightning.training.callbacks",
    "ssdm_lightning.metrics": "ssdm_lightning.evaluation.metrics",
    "ssdm_lightning.report": "ssdm_lightning.evaluation.report",
    "ssdm_lightning.writers": "ssdm_lightning.outputs.writers",
    "ssdm_lightning.geometry": "ssdm_lightning.outputs.geometry",
    "ssdm_lightning.export": "ssdm_lightning.outputs.export",
    "ssdm_lightning.hardware": "ssdm_lightning.system.hardware",
    "ssdm_lightning.accelerator": "ssdm_lightning.system.accelerator",
}


class MovedModules(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """A finder for the old paths of :data:`MOVED` whose loader hands back the new module itself."""

    def find_spec(self, fullname: str, path=None, target=None):
        if fullname in MOVED:
            return importlib.util.spec_from_loader(fullname, self)
        return None

    def create_module(self, spec) -> ModuleType:
        return importlib.import_module(MOVED[spec.name])

    def exec_module(self, module: ModuleType) -> None:  # already executed under its new name
        pass


def install() -> None:
    if not any(isinstance(finder, MovedModules) for finder in sys.meta_path):
        sys.meta_path.append(MovedModules())
