"""ssdm's zoo of patch-similarity metrics behind one banded-similarity interface (imports torch only)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch

from .base import StereoMetric
from .embedding import L2Embedding, SiameseUnshared
from .handcrafted import AbsoluteDifference, Census
from .mccnn import ACRT_HEAD_INITS, MCCNNAcrt, MCCNNFst, MCCNNFstSkip, bilateral_pool, guide_weights, guided_conv2d
from .pretrained import (
    PIPELINE_SETTINGS,
    PRETRAINED,
    ShippedWeights,
    list_pretrained,
    model_card,
    pipeline_settings,
    pretrained,
)
from .registry import Registry, build_from_config, object_config, registered_name
from .similarity import band_similarity, band_to_dense

__all__ = [
    "StereoMetric",
    "MCCNNFst",
    "MCCNNFstSkip",
    "MCCNNAcrt",
    "ACRT_HEAD_INITS",
    "L2Embedding",
    "SiameseUnshared",
    "AbsoluteDifference",
    "Census",
    "band_similarity",
    "band_to_dense",
    "bilateral_pool",
    "guide_weights",
    "guided_conv2d",
    "get_model",
    "list_models",
    "build_metric",
    "metric_config",
    "metric_spec",
    "metric_name",
    "MODELS",
    "pretrained",
    "list_pretrained",
    "model_card",
    "PRETRAINED",
    "PIPELINE_SETTINGS",
    "pipeline_settings",
    "ShippedWeights",
    "Registry",
]

MODELS: Registry[type[StereoMetric]] = Registry(
    "model",
    {
        "mccnn_fst": MCCNNFst,
        "mccnn_fst_skip": MCCNNFstSkip,
        "mccnn_acrt": MCCNNAcrt,
        "l2_embedding": L2Embedding,
        "siamese_unshared": SiameseUnshared,
        "ad": AbsoluteDifference,
        "census": Census,
    },
)


def list_models() -> list[str]:
    """Names accepted by :func:`get_model`."""
    return MODELS.names()


def get_model(name: str, **kwargs: Any) -> StereoMetric:
    """Build a metric by name, e.g. ``get_model("mccnn_fst", preset="middlebury")``."""
    return MODELS.lookup(name)(**kwargs)


def metric_name(metric: StereoMetric | type[StereoMetric] | str | Mapping[str, Any]) -> str:
    """The registry name of a metric's class (``"mccnn_fst"``), else the class name; ``metric`` may also be
    what a checkpoint holds (:func:`metric_spec`)."""
    if isinstance(metric, str):
        return metric
    if isinstance(metric, Mapping):
        with torch.device("meta"):  # only its class is wanted: no weights allocated, no random draws
            metric = build_metric(metric)
    return registered_name(MODELS, metric if isinstance(metric, type) else type(metric))


def metric_config(metric: StereoMetric) -> dict[str, Any]:
    """``{"class_path": "zoo.MCCNNFst", "init_args": {...}}`` of a metric: plain values (each ``__init__``
    argument is kept, resolved, as an attribute of the same name) that :func:`build_metric` turns back into
    the same architecture."""
    return object_config(metric, MODELS, __name__)


def metric_spec(metric: StereoMetric) -> str | dict[str, Any]:
    """How a checkpoint names a metric's architecture: its registry name where the metric is that model with
    its preset's settings (``"mccnn_fst"``, as ``get_model(name, preset=...)`` builds it), else
    :func:`metric_config` (other layer counts, features, windows...)."""
    name = metric_name(metric)
    if name in MODELS:
        with torch.device("meta"):  # the preset's settings only: no weights allocated, no random draws
            preset_model = MODELS[name](preset=metric.preset)
        if metric_config(metric) == metric_config(preset_model):
            return name
    return metric_config(metric)


def build_metric(net: str | Mapping[str, Any] | StereoMetric, preset: str = "kitti") -> StereoMetric:
    """A metric from a registry name (built with ``preset``), a ``class_path`` / ``init_args`` mapping
    (:func:`metric_config`'s form) or an object (returned as is).

    Raises:
        ValueError: an unknown name or class, or an argument the class does not take (listing the valid ones).
    """
    if isinstance(net, StereoMetric):
        return net
    if isinstance(net, str):
        return get_model(net, preset=preset)
    if not isinstance(net, Mapping) or "class_path" not in net:
        raise ValueError(
            f"a metric is a name ({', '.join(list_models())}), a StereoMetric or a "
            f"{{class_path, init_args}} mapping, got {net!r}"
        )
    return build_from_config(net, StereoMetric, MODELS, __name__, "metric")
