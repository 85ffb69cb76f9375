"""Stereo datasets and LightningDataModules for ssdm (never imports ssdm_lightning)."""

from .base import StereoDataModule
from .lines import LineTripletDataset, PairDataset, pair_to_sample
from .motorcycle import MotorcycleDataModule, load_motorcycle
from .pairs import DatasetNotFoundError, StereoPair, normalize_image, to_gray
from .synthetic import SyntheticDataModule, make_synthetic_pair

DATAMODULES: dict[str, type[StereoDataModule]] = {
    "motorcycle": MotorcycleDataModule,
    "synthetic": SyntheticDataModule,
}


def list_datamodules() -> list[str]:
    """Names accepted by :func:`get_datamodule`."""
    return sorted(DATAMODULES)


def get_datamodule(name: str, **kwargs) -> StereoDataModule:
    """Build a datamodule by name, e.g. ``get_datamodule("motorcycle", lines_per_batch=16)``."""
    if name not in DATAMODULES:
        raise ValueError(f"unknown dataset {name!r}; valid: {', '.join(list_datamodules())}")
    return DATAMODULES[name](**kwargs)


__all__ = [
    "DATAMODULES",
    "get_datamodule",
    "list_datamodules",
    "StereoDataModule",
    "LineTripletDataset",
    "PairDataset",
    "pair_to_sample",
    "MotorcycleDataModule",
    "SyntheticDataModule",
    "make_synthetic_pair",
    "load_motorcycle",
    "DatasetNotFoundError",
    "StereoPair",
    "normalize_image",
    "to_gray",
]
