"""Inference: a rectified pair to its disparity map and validity mask.

:mod:`.api` holds the one call from Python (:func:`disparity`, :func:`load_weights`); :mod:`.pair` the path from
a pair to its map that ``ssdm predict``, ``ssdm test``, validation and :func:`disparity` share
(:func:`predict_pair`, :class:`PredictOptions`); :mod:`.memory` the memory checks before any work.
:mod:`.weights` reads checkpoints for it without the training stack.
"""

from __future__ import annotations

from .api import check_image_size, default_max_disparity, disparity, load_weights
from .memory import (
    MemoryLimitError,
    NotEnoughMemoryError,
    available_memory,
    band_margin,
    band_windows,
    check_memory,
    memory_limit,
    naming_pair,
    peak_volume_factor,
)
from .pair import (
    Prediction,
    PredictOptions,
    cost_ratio,
    disparity_and_labels,
    evaluation_disparities,
    pipeline_disparity,
    predict_pair,
    predict_volume,
    similarity_kind,
    textured,
    validity_mask,
    wta_disparities,
)

__all__ = [
    "PredictOptions",
    "Prediction",
    "cost_ratio",
    "validity_mask",
    "textured",
    "predict_pair",
    "predict_volume",
    "disparity_and_labels",
    "pipeline_disparity",
    "evaluation_disparities",
    "disparity",
    "load_weights",
    "check_image_size",
    "default_max_disparity",
    "similarity_kind",
    "NotEnoughMemoryError",
    "naming_pair",
    "MemoryLimitError",
    "memory_limit",
    "check_memory",
    "available_memory",
    "peak_volume_factor",
    "band_margin",
    "wta_disparities",
    "band_windows",
]
