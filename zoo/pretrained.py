"""Pretrained weights shipped inside the package (trained by ssdm itself; see each model card)."""

from __future__ import annotations

from importlib import resources

import torch

from .base import StereoMetric

__all__ = ["PRETRAINED", "PIPELINE_SETTINGS", "pretrained", "list_pretrained", "model_card", "pipeline_settings"]

# name -> (zoo model, its constructor arguments, weights file, model card) inside zoo/weights/
PRETRAINED: dict[str, tuple[str, dict, str, str]] = {
    # mccnn_fst_mb fine-tuned on the 53 unlabelled driving pairs: the best metric on unseen KITTI pairs (an 11x11
    # fst_skip, the middlebury preset's tower; the name held the plain 9x9 fst until 2026-12-23)
    "mccnn_fst_kitti": ("mccnn_fst_skip", {"preset": "middlebury"}, "mccnn_fst_kitti.pt", "mccnn_fst_kitti.md"),
    # the plain MC-CNN fst of the kitti preset (4 layers, 9x9), 60 minutes on the same driving pairs
    "mccnn_fst_kitti_9x9": ("mccnn_fst", {"preset": "kitti"}, "mccnn_fst_kitti_9x9.pt", "mccnn_fst_kitti_9x9.md"),
    "mccnn_fst_mb": ("mccnn_fst_skip", {"preset": "middlebury"}, "mccnn_fst_mb.pt", "mccnn_fst_mb.md"),
    # the same network fine-tuned with guided convolutions (a weightless setting: the module builds it so)
    "mccnn_fst_mb_guided": (
        "mccnn_fst_skip",
        {"preset": "middlebury", "guide_gamma": 1.0},
        "mccnn_fst_mb_guided.pt",
        "mccnn_fst_mb_guided.md",
    ),
}


# shipped weights -> pipeline preset -> the settings chosen for these weights on the preset's validation pool
# (benchmarks/pool_select.py --tune, by the rule of docs/selection.md); plain PipelineConfig field values that
# replace the preset's. MC-CNN tuned its post-processing per data set and network; a preset not named here keeps
# MC-CNN's own settings.
PIPELINE_SETTINGS: dict[str, dict[str, dict]] = {
    # the indoor pool's search for each (its model card and docs/results.md "Validation pools" give the tables);
    # the left-right check's occlusion fill does most of the gain
    "mccnn_fst_mb": {"middlebury": {"alpha1": 1.0, "lr_check": True, "pi1": 1.15, "pi2": 12.15}},
    "mccnn_fst_mb_guided": {"middlebury": {"alpha1": 1.0, "lr_check": True, "pi1": 1.15, "pi2": 12.15, "tau_so": 0.3}},
}


def pipeline_settings(name: str, preset: str) -> dict:
    """The pipeline settings chosen for shipped weights ``name`` under ``preset`` (``{}``: the preset's own).

    Raises:
        ValueError: an unknown weights name (the message lists the valid ones).
    """
    if name not in PRETRAINED:
        raise ValueError(f"unknown pretrained metric {name!r}; valid: {', '.join(list_pretrained())}")
    base = preset[: -len("_ext")] if preset.endswith("_ext") else preset
    return dict(PIPELINE_SETTINGS.get(name, {}).get(base, {}))


def list_pretrained() -> list[str]:
    """Names accepted by :func:`pretrained`."""
    return sorted(PRETRAINED)


def _resource(filename: str):
    return resources.files(__package__).joinpath("weights", filename)


def model_card(name: str) -> str:
    """The model card (data, strategy, steps, errors) of a pretrained metric."""
    if name not in PRETRAINED:
        raise ValueError(f"unknown pretrained metric {name!r}; valid: {', '.join(list_pretrained())}")
    return _resource(PRETRAINED[name][3]).read_text()


def pretrained(name: str, map_location: str | torch.device = "cpu") -> StereoMetric:
    """A zoo metric with shipped weights, in eval mode: ``zoo.pretrained("mccnn_fst_kitti")``.

    Raises:
        ValueError: an unknown name (the message lists the valid ones).
        FileNotFoundError: the weights file is missing from this installation (names it).
    """
    from . import get_model  # the registry lives in the package root

    if name not in PRETRAINED:
        raise ValueError(f"unknown pretrained metric {name!r}; valid: {', '.join(list_pretrained())}")
    model_name, kwargs, filename, _ = PRETRAINED[name]
    resource = _resource(filename)
    if not resource.is_file():
        raise FileNotFoundError(f"pretrained weights {filename} are missing from {resource.parent}")
    model = get_model(model_name, **kwargs)
    with resources.as_file(resource) as path:
        state = torch.load(path, map_location=map_location, weights_only=True)
    model.load_state_dict(state)
    return model.eval()
