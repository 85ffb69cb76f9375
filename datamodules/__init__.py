"""Stereo datasets and LightningDataModules for ssdm (never imports ssdm_lightning).

Datasets are read exactly as downloaded (see each module for its layout); ``setup`` checks every file first.

The names below are loaded on first use (PEP 562): ``from datamodules.lines import pair_to_sample`` or
``datamodules.read_gray`` reads files and images without importing Lightning (``datamodules.base`` does, about
2-3 s on a 2-core CPU), so ``ssdm_lightning.inference.disparity`` never waits for it.
"""

from __future__ import annotations

import importlib
from typing import Any

# each public name -> the submodule that defines it
_SOURCES: dict[str, str] = {
    name: module
    for module, names in {
        "base": "StereoDataModule summarize_pairs",
        "files": "FileStereoDataModule",
        "folder": "StereoFolderDataModule",
        "formats": "ImageHeader UnreadableFileError image_header image_size read_disparity_pfm read_gray read_image "
        "read_kitti_disparity read_pfm write_kitti_disparity write_pfm",
        "kitti": "Kitti2012DataModule Kitti2012ExtDataModule Kitti2015DataModule Kitti2015ExtDataModule KittiDataModule",
        "lines": "LineTripletDataset PairDataset pair_to_sample",
        "middlebury": "MiddleburyDataModule",
        "mixture": "MixtureDataModule shared_images",
        "motorcycle": "MotorcycleDataModule load_motorcycle",
        "occlusion": "occluded_from_disparity",
        "pairs": "DataError DatasetNotFoundError LazyStereoPair StereoPair check_max_disparity normalize_image "
        "photometric_error to_gray",
        "pools": "POOLS PoolDataModule gt_fits list_pools",
        "sampling": "LineBatchSampler",
        "synthetic": "SyntheticDataModule make_synthetic_pair",
    }.items()
    for name in names.split()
}

# the names the CLI and the configs use (the paper's code's set names, plus ours) -> their classes
_REGISTERED = {
    "motorcycle": "MotorcycleDataModule",
    "kitti2012": "Kitti2012DataModule",
    "kitti2015": "Kitti2015DataModule",
    "kitti2012_ext": "Kitti2012ExtDataModule",
    "kitti2015_ext": "Kitti2015ExtDataModule",
    "middlebury": "MiddleburyDataModule",
    "stereo_folder": "StereoFolderDataModule",
    "synthetic": "SyntheticDataModule",
    "mixture": "MixtureDataModule",
    "pool": "PoolDataModule",
}


def __getattr__(name: str) -> Any:
    """A public name's value, its submodule imported on first use (then kept in this module's namespace)."""
    if name == "DATAMODULES":
        from zoo.registry import Registry  # the one registry helper: zoo imports torch only

        value: Any = Registry("datamodule", {key: __getattr__(cls) for key, cls in _REGISTERED.items()})
    elif name in _SOURCES:
        value = getattr(importlib.import_module(f".{_SOURCES[name]}", __name__), name)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


def list_datamodules() -> list[str]:
    """The registered datamodule names, sorted."""
    return sorted(__getattr__("DATAMODULES"))


def get_datamodule(name: str, **kwargs):
    """Build the datamodule registered as ``name`` with ``kwargs`` (no file is read until ``setup``)."""
    return __getattr__("DATAMODULES").lookup(name)(**kwargs)


# every public name: the helpers above and each name of _SOURCES (in its module's order)
__all__ = ["DATAMODULES", "get_datamodule", "list_datamodules", *_SOURCES]
