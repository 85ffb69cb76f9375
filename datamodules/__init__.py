"""Stereo datasets and LightningDataModules for ssdm (never imports ssdm_lightning).

Datasets are read exactly as downloaded (see each module for its layout); ``setup`` checks every file first.
"""

from __future__ import annotations

from zoo.registry import Registry  # the one registry helper: zoo imports torch only

from .base import StereoDataModule, summarize_pairs
from .files import FileStereoDataModule
from .folder import StereoFolderDataModule
from .formats import (
    ImageHeader,
    UnreadableFileError,
    image_header,
    image_size,
    read_disparity_pfm,
    read_gray,
    read_image,
    read_kitti_disparity,
    read_pfm,
    write_kitti_disparity,
    write_pfm,
)
from .kitti import (
    Kitti2012DataModule,
    Kitti2012ExtDataModule,
    Kitti2015DataModule,
    Kitti2015ExtDataModule,
    KittiDataModule,
)
from .lines import LineTripletDataset, PairDataset, pair_to_sample
from .middlebury import MiddleburyDataModule
from .mixture import MixtureDataModule, shared_images
from .motorcycle import MotorcycleDataModule, load_motorcycle
from .occlusion import occluded_from_disparity
from .pairs import (
    DataError,
    DatasetNotFoundError,
    LazyStereoPair,
    StereoPair,
    check_max_disparity,
    normalize_image,
    photometric_error,
    to_gray,
)
from .pools import POOLS, PoolDataModule, gt_fits, list_pools
from .sampling import LineBatchSampler
from .synthetic import SyntheticDataModule, make_synthetic_pair

# the names the CLI and the configs use (the paper's code's set names, plus ours)
DATAMODULES: Registry[type[StereoDataModule]] = Registry(
    "datamodule",
    {
        "motorcycle": MotorcycleDataModule,
        "kitti2012": Kitti2012DataModule,
        "kitti2015": Kitti2015DataModule,
        "kitti2012_ext": Kitti2012ExtDataModule,
        "kitti2015_ext": Kitti2015ExtDataModule,
        "middlebury": MiddleburyDataModule,
        "stereo_folder": StereoFolderDataModule,
        "synthetic": SyntheticDataModule,
        "mixture": MixtureDataModule,
        "pool": PoolDataModule,
    },
)


def list_datamodules() -> list[str]:
    """The registered datamodule names, sorted."""
    return sorted(DATAMODULES)


def get_datamodule(name: str, **kwargs) -> StereoDataModule:
    """Build the datamodule registered as ``name`` with ``kwargs`` (no file is read until ``setup``)."""
    return DATAMODULES.lookup(name)(**kwargs)


__all__ = [
    "DATAMODULES",
    "get_datamodule",
    "list_datamodules",
    "StereoDataModule",
    "FileStereoDataModule",
    "summarize_pairs",
    "KittiDataModule",
    "Kitti2012DataModule",
    "Kitti2015DataModule",
    "Kitti2012ExtDataModule",
    "Kitti2015ExtDataModule",
    "MiddleburyDataModule",
    "MixtureDataModule",
    "PoolDataModule",
    "POOLS",
    "list_pools",
    "gt_fits",
    "shared_images",
    "StereoFolderDataModule",
    "MotorcycleDataModule",
    "load_motorcycle",
    "occluded_from_disparity",
    "LineTripletDataset",
    "PairDataset",
    "pair_to_sample",
    "SyntheticDataModule",
    "make_synthetic_pair",
    "LineBatchSampler",
    "DatasetNotFoundError",
    "DataError",
    "check_max_disparity",
    "UnreadableFileError",
    "ImageHeader",
    "image_header",
    "StereoPair",
    "LazyStereoPair",
    "normalize_image",
    "photometric_error",
    "to_gray",
    "read_disparity_pfm",
    "read_pfm",
    "write_pfm",
    "read_kitti_disparity",
    "write_kitti_disparity",
    "read_image",
    "read_gray",
    "image_size",
]
