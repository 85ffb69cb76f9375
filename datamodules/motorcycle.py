"""Middlebury 2014 Motorcycle at quarter size, as shipped inside scikit-image's wheel: the demo data."""

from __future__ import annotations

from typing import Any

import numpy as np

from .base import StereoDataModule
from .occlusion import nonoccluded_from_disparity
from .pairs import StereoPair, to_gray

__all__ = ["MotorcycleDataModule", "load_motorcycle"]


def load_motorcycle(max_disparity: int = 64) -> StereoPair:
    """The Motorcycle pair from ``skimage.data.stereo_motorcycle()``.

    Its ground truth marks invalid pixels with ``+inf`` (not NaN, as its docstring says); they become
    ``valid = False``. It ships no occlusion mask: ``nonocc`` drops the pixels that
    :func:`~datamodules.occlusion.occluded_from_disparity` finds occluded (10.7% of the valid ones).
    """
    from skimage import data  # optional heavy import, only when the demo data is used

    left, right, disparity = data.stereo_motorcycle()
    disparity = np.asarray(disparity, dtype=np.float32)
    valid = np.isfinite(disparity) & (disparity > 0)
    disparity = np.where(valid, disparity, 0.0).astype(np.float32)
    return StereoPair(
        name="middlebury2014/Motorcycle-quarter",
        left=to_gray(left),
        right=to_gray(right),
        max_disparity=max_disparity,
        disparity=disparity,
        valid=valid,
        nonocc=nonoccluded_from_disparity(disparity, valid),
    )


class MotorcycleDataModule(StereoDataModule):
    """Trains on the Motorcycle pair's lines (no GT used by the semi-supervised strategies) and evaluates
    on the whole pair (transductive, as the paper's own evaluation on seen, unlabeled images).

    Args:
        max_disparity: disparity range searched (the quarter-size pair's GT reaches about 60).

    See :class:`StereoDataModule` for the rest.
    """

    def __init__(self, max_disparity: int | None = 64, **kwargs: Any) -> None:
        super().__init__(max_disparity=max_disparity, **kwargs)

    def load_pairs(self, split: str) -> list[StereoPair]:
        return [load_motorcycle(self.max_disparity if self.max_disparity is not None else 64)]
