"""ssdm's zoo of patch-similarity metrics behind one banded-similarity interface (imports torch only)."""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Mapping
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
    "build_metric",
    "metric_config",
    "metric_spec",
    "metric_name",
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


def _arguments(cls: type) -> list[str]:
    params = inspect.signature(cls.__init__).parameters.values()
    return [p.name for p in params if p.name != "self" and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]


def metric_name(metric: StereoMetric | type[StereoMetric] | str | Mapping[str, Any]) -> str:
    """The registry name of a metric's class (``"mccnn_fst"``), else the class name; ``metric`` may also be
    what a checkpoint holds (:func:`metric_spec`)."""
    if isinstance(metric, str):
        return metric
    if isinstance(metric, Mapping):
        metric = build_metric(metric)
    cls = metric if isinstance(metric, type) else type(metric)
    return next((name for name, known in MODELS.items() if known is cls), cls.__name__)


def metric_config(metric: StereoMetric) -> dict[str, Any]:
    """``{"class_path": "zoo.MCCNNFst", "init_args": {...}}`` of a metric: plain values (each ``__init__``
    argument is kept, resolved, as an attribute of the same name) that :func:`build_metric` turns back into
    the same architecture."""
    cls = type(metric)
    missing = [name for name in _arguments(cls) if not hasattr(metric, name)]
    if missing:
        raise TypeError(f"{cls.__name__} keeps no attribute for its argument(s) {', '.join(missing)}")
    path = f"{__name__}.{cls.__qualname__}" if MODELS.get(metric_name(cls)) is cls else f"{cls.__module__}.{cls.__qualname__}"
    return {"class_path": path, "init_args": {name: getattr(metric, name) for name in _arguments(cls)}}


def metric_spec(metric: StereoMetric) -> str | dict[str, Any]:
    """How a checkpoint names a metric's architecture: its registry name where the metric is that model with
    its preset's settings (``"mccnn_fst"``, as ``get_model(name, preset=...)`` builds it), else
    :func:`metric_config` (other layer counts, features, windows...)."""
    name = metric_name(metric)
    if name in MODELS and metric_config(metric) == metric_config(MODELS[name](preset=metric.preset)):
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
        raise ValueError(f"a metric is a name ({', '.join(list_models())}), a StereoMetric or a "
                         f"{{class_path, init_args}} mapping, got {net!r}")
    path = str(net["class_path"])
    module, _, name = path.rpartition(".")
    try:
        cls = getattr(importlib.import_module(module or __name__), name)
    except (ImportError, AttributeError):
        raise ValueError(f"metric class {path!r} cannot be imported; valid: "
                         f"{', '.join(f'{__name__}.{c.__name__}' for c in MODELS.values())}") from None
    if not (isinstance(cls, type) and issubclass(cls, StereoMetric)):
        raise ValueError(f"{path!r} is not a StereoMetric")
    args = dict(net.get("init_args") or {})
    unknown = sorted(set(args) - set(_arguments(cls)))
    if unknown:
        raise ValueError(f"{cls.__name__} does not take {', '.join(unknown)}; valid: {', '.join(_arguments(cls))}")
    return cls(**args)
