"""Pretrained weights shipped inside the package (trained by ssdm itself; see each model card)."""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources

import torch

from .base import StereoMetric
from .registry import Registry

__all__ = [
    "PRETRAINED",
    "PIPELINE_SETTINGS",
    "ShippedWeights",
    "pretrained",
    "list_pretrained",
    "model_card",
    "pipeline_settings",
]


@dataclass(frozen=True)
class ShippedWeights:
    """One entry of :data:`PRETRAINED`: weights shipped inside the package, under ``zoo/weights/``.

    Attributes:
        model: the zoo model they fit (``"mccnn_fst_skip"``).
        arguments: its constructor arguments (``{"preset": "middlebury"}``; weightless settings such as
            ``guide_gamma`` too, which the module builds the net with).
        weights: the state-dict file.
        card: the model card (training data, strategy, steps, errors on the validation pools).
        pipeline: pipeline preset -> the settings chosen for these weights on the preset's validation pool
            (``benchmarks/pool_select.py --tune``, by the rule of docs/selection.md): plain ``PipelineConfig``
            field values that replace the preset's. MC-CNN tuned its post-processing per data set and
            network; a preset not named here keeps MC-CNN's own settings.
    """

    model: str
    arguments: dict = field(default_factory=dict)
    weights: str = ""
    card: str = ""
    pipeline: dict[str, dict] = field(default_factory=dict)


# the indoor pool's searches (the model cards and docs/results.md "Validation pools" give the tables); the left-right
# check's occlusion fill does most of the gain. mccnn_fst_mb's since 2026-12-24 (SGM penalties twice the preset's);
# the guided fine-tune's were searched for the mccnn_fst_mb of 2026-12-18 it started from
_INDOOR_SETTINGS = {"alpha1": 2.5, "lr_check": True, "pi1": 4.6, "pi2": 48.6}
_GUIDED_SETTINGS = {"alpha1": 1.0, "lr_check": True, "pi1": 1.15, "pi2": 12.15, "tau_so": 0.3}

# the fast tier's network (docs/speed.md "The fast tier"): MC-CNN fst's 5 layers and 11x11 patch at 24 maps, an 8-map skip
_FAST_ARGUMENTS = {"preset": "middlebury", "features": 24, "skip_features": 8}

PRETRAINED: Registry[ShippedWeights] = Registry(
    "pretrained metric",
    {
        # the mccnn_fst_mb of 2026-12-18 fine-tuned on the 53 unlabelled driving pairs: the best metric on unseen
        # KITTI pairs (an 11x11 fst_skip, the middlebury preset's tower; the name held the plain 9x9 fst until
        # 2026-12-23)
        "mccnn_fst_kitti": ShippedWeights(
            "mccnn_fst_skip", {"preset": "middlebury"}, "mccnn_fst_kitti.pt", "mccnn_fst_kitti.md"
        ),
        # the fast driving tier (issue 42): mccnn_fst_mb_fast fine-tuned on the same driving pairs as mccnn_fst_kitti
        "mccnn_fst_kitti_fast": ShippedWeights(
            "mccnn_fst_skip", _FAST_ARGUMENTS, "mccnn_fst_kitti_fast.pt", "mccnn_fst_kitti_fast.md"
        ),
        # the plain MC-CNN fst of the kitti preset (4 layers, 9x9), 60 minutes on the same driving pairs
        "mccnn_fst_kitti_9x9": ShippedWeights(
            "mccnn_fst", {"preset": "kitti"}, "mccnn_fst_kitti_9x9.pt", "mccnn_fst_kitti_9x9.md"
        ),
        # the 11x11 fst_skip trained on the 13 MiddEval3 pairs alone (2026-12-24, issue 38: 3 seeds by the rule of
        # docs/selection.md; the 52-pair mixture's weights of 2026-12-18 were worse on the indoor pool)
        "mccnn_fst_mb": ShippedWeights(
            "mccnn_fst_skip",
            {"preset": "middlebury"},
            "mccnn_fst_mb.pt",
            "mccnn_fst_mb.md",
            pipeline={"middlebury": _INDOOR_SETTINGS},
        ),
        # the fast indoor tier (issue 42): mccnn_fst_mb's recipe with 24 maps and an 8-map skip (0.15x its FLOPs)
        "mccnn_fst_mb_fast": ShippedWeights(
            "mccnn_fst_skip",
            _FAST_ARGUMENTS,
            "mccnn_fst_mb_fast.pt",
            "mccnn_fst_mb_fast.md",
            pipeline={"middlebury": {"lr_check": True}},
        ),
        # the mccnn_fst_mb of 2026-12-18 fine-tuned with guided convolutions (a weightless setting: the module
        # builds it so); on the indoor pool it is now behind mccnn_fst_mb (7.20 against 6.15 after the pipeline)
        "mccnn_fst_mb_guided": ShippedWeights(
            "mccnn_fst_skip",
            {"preset": "middlebury", "guide_gamma": 1.0},
            "mccnn_fst_mb_guided.pt",
            "mccnn_fst_mb_guided.md",
            pipeline={"middlebury": _GUIDED_SETTINGS},
        ),
    },
)

# shipped weights -> pipeline preset -> their settings (each entry's ``pipeline``), for a reader of the table
PIPELINE_SETTINGS: dict[str, dict[str, dict]] = {name: w.pipeline for name, w in PRETRAINED.items() if w.pipeline}


def pipeline_settings(name: str, preset: str) -> dict:
    """The pipeline settings chosen for shipped weights ``name`` under ``preset`` (``{}``: the preset's own).

    Raises:
        ValueError: an unknown weights name (the message lists the valid ones).
    """
    entry = PRETRAINED.lookup(name)
    base = preset[: -len("_ext")] if preset.endswith("_ext") else preset
    return dict(entry.pipeline.get(base, {}))


def list_pretrained() -> list[str]:
    """Names accepted by :func:`pretrained`."""
    return PRETRAINED.names()


def _resource(filename: str):
    return resources.files(__package__).joinpath("weights", filename)


def model_card(name: str) -> str:
    """The model card (data, strategy, steps, errors) of a pretrained metric."""
    return _resource(PRETRAINED.lookup(name).card).read_text()


def pretrained(name: str, map_location: str | torch.device = "cpu") -> StereoMetric:
    """A zoo metric with shipped weights, in eval mode: ``zoo.pretrained("mccnn_fst_kitti")``.

    Raises:
        ValueError: an unknown name (the message lists the valid ones).
        FileNotFoundError: the weights file is missing from this installation (names it).
    """
    from . import get_model  # the registry lives in the package root

    entry = PRETRAINED.lookup(name)
    resource = _resource(entry.weights)
    if not resource.is_file():
        raise FileNotFoundError(f"pretrained weights {entry.weights} are missing from {resource.parent}")
    model = get_model(entry.model, **entry.arguments)
    with resources.as_file(resource) as path:
        state = torch.load(path, map_location=map_location, weights_only=True)
    model.load_state_dict(state)
    return model.eval()
