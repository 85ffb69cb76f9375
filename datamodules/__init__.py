"""Stereo datasets and LightningDataModules for ssdm (never imports ssdm_lightning)."""

from .base import StereoDataModule
from .lines import LineTripletDataset, PairDataset, pair_to_sample
from .motorcycle import MotorcycleDataModule, load_motorcycle
from .pairs import DatasetNotFoundError, StereoPair, normalize_image, to_gray

__all__ = [
    "StereoDataModule",
    "LineTripletDataset",
    "PairDataset",
    "pair_to_sample",
    "MotorcycleDataModule",
    "load_motorcycle",
    "DatasetNotFoundError",
    "StereoPair",
    "normalize_image",
    "to_gray",
]
