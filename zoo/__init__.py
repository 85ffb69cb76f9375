"""ssdm's zoo of patch-similarity metrics behind one banded-similarity interface (imports torch only)."""

from __future__ import annotations

from typing import Any

from .base import StereoMetric
from .embedding import L2Embedding, SiameseUnshared
from .handcrafted import AbsoluteDifference, Census
from .mccnn import MCCNNAcrt, MCCNNFst
from .pretrained import PRETRAINED, list_pretrained, model_card, pretrained
from .similarity import band_similarity, band_to_dense

__all__ = [
    "StereoMetric",
    "MCCNNFst",
    "MCCNNAcrt",
    "L2Embedding",
    "SiameseUnshared",
    "AbsoluteDifference",
    "Census",
    "band_similarity",
    "band_to_dense",
    "get_model",
    "list_models",
    "MODELS",
    "pretrained",
    "list_pretrained",
    "model_card",
    "PRETRAINED",
]

MODELS: dict[str, type[StereoMetric]] = {
    "mccnn_fst": MCCNNFst,
    "mccnn_acrt": MCCNNAcrt,
    "l2_embedding": L2Embedding,
    "siamese_unshared": SiameseUnshared,
    "ad": AbsoluteDifference,
    "census": Census,
}


def list_models() -> list[str]:
    """Names accepted by :func:`get_model`."""
    return sorted(MODELS)


def get_model(name: str, **kwargs: Any) -> StereoMetric:
    """Build a metric by name, e.g. ``get_model("mccnn_fst", preset="middlebury")``."""
    if name not in MODELS:
        raise ValueError(f"unknown model {name!r}; valid: {', '.join(list_models())}")
    return MODELS[name](**kwargs)
