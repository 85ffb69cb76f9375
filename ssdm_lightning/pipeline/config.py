"""The pipeline's settings: one dataclass of plain typed fields, MC-CNN fst's published presets, YAML loading."""

from __future__ import annotations

import dataclasses
import numbers
import warnings
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from ssdm_lightning.system.accelerator import BACKENDS

__all__ = ["PipelineConfig", "STEPS", "PRESETS", "load_pipeline_config"]

# Steps in the order they run; ``stop_after`` names one (MC-CNN's ``sm_terminate``). "cost" is the WTA
# of the raw volume, "shift" that after shiftable windows (when ``shift_radius`` > 0), "asw" that of the
# volume after adaptive support weights (when ``asw`` is on);
# "occlusion" and "mismatch" are the two fills after the left-right check.
STEPS = ("cost", "shift", "asw", "cbca1", "sgm", "cbca2", "occlusion", "mismatch", "subpixel", "median", "bilateral")


# what each field's annotation admits (``from __future__ import annotations``: annotations are strings)
_FIELD_TYPES = {"int": (numbers.Integral,), "float": (numbers.Real,), "bool": (bool,), "str": (str,)}
_FIELD_NAMES = {"int": "an integer", "float": "a number", "bool": "true or false", "str": "a name"}


@dataclass
class PipelineConfig:
    """MC-CNN's post-processing settings (names follow MC-CNN's options).

    Attributes:
        similarity: how the similarity volume becomes a cost (``"cosine01"``: cost = 1 - 2 s = -cos for the
            zoo's (cos+1)/2, MC-CNN's fst units, so pi1 / pi2 apply unchanged; ``"negate"``: cost = -s).
        shift_radius: shiftable windows, first of all steps (not in MC-CNN;
            :func:`~ssdm_lightning.pipeline.aggregation.shiftable_windows`): each similarity becomes the best
            of its neighbours' within ``shift_radius`` at the same disparity; 0 (the default) off. The
            metric's patch half-side (5 for an 11x11 patch) shifts the window as far as it still holds the pixel.
        asw: adaptive-support-weight aggregation of the similarities on/off, after ``shift_radius`` (not in MC-CNN;
            :func:`~ssdm_lightning.pipeline.aggregation.adaptive_support`). Without a right-view volume the
            right view is read from the aggregated left one.
        asw_radius, asw_gamma_color, asw_gamma_distance: its window half-side (>= 1) and weight scales
            (colour in the normalised images' units, distance in pixels; > 0).
        aggregation: cross-based cost aggregation on/off (``cbca_i1`` before, ``cbca_i2`` after SGM).
        cbca_l1, cbca_tau1: cross arm length and intensity limits (MC-CNN's L1, tau1).
        cbca_i1, cbca_i2: aggregation iterations before and after SGM.
        sgm: semi-global matching on/off.
        pi1, pi2, q1, q2, alpha1, tau_so: SGM penalties, edge divisors, vertical P1 divisor, edge threshold.
        lr_check: left-right consistency check on/off (``fill_occlusions``/``fill_mismatches`` choose fills).
        lr_threshold: ``|d0 - d1| <`` this is consistent (1.1).
        fill_occlusions: occlusions from the nearest correct pixel to the left.
        fill_mismatches: mismatches by the median over 16 rays.
        subpixel: parabola fit on/off.
        median: median filter on/off; ``median_size`` its window side.
        bilateral: thresholded bilateral on/off; ``blur_sigma``, ``blur_t`` its sigma and threshold.
        stop_after: the last step to run, one of :data:`STEPS` (``"bilateral"``: the whole pipeline).
        disparity_chunk: disparities aggregated at once in CBCA (memory bound, not a result change).
        backend: ``"auto"`` (the compiled numba kernels of SGM and mismatch filling for CPU volumes when numba
            is installed, ``pip install 'ssdm[fast]'``; torch otherwise), ``"torch"`` or ``"numba"``. The
            same disparities either way; not a result change.
    """

    similarity: str = "cosine01"
    shift_radius: int = 0
    asw: bool = False
    asw_radius: int = 8
    asw_gamma_color: float = 0.2
    asw_gamma_distance: float = 17.5
    aggregation: bool = False
    cbca_l1: int = 0
    cbca_tau1: float = 0.0
    cbca_i1: int = 0
    cbca_i2: int = 0
    sgm: bool = True
    pi1: float = 2.3
    pi2: float = 18.38
    q1: float = 3.0
    q2: float = 2.0
    alpha1: float = 1.25
    tau_so: float = 0.08
    lr_check: bool = True
    lr_threshold: float = 1.1
    fill_occlusions: bool = True
    fill_mismatches: bool = True
    subpixel: bool = True
    median: bool = True
    median_size: int = 5
    bilateral: bool = True
    blur_sigma: float = 4.64
    blur_t: float = 5.0
    stop_after: str = "bilateral"
    disparity_chunk: int = 16
    backend: str = "auto"

    def __post_init__(self) -> None:
        for field in fields(self):  # a YAML's `median_size: five` was a TypeError in the comparisons below
            if field.name in ("shift_radius", "asw_radius"):  # their own checks below say type and range at once
                continue
            value, kinds = getattr(self, field.name), _FIELD_TYPES.get(str(field.type))
            if field.type == "bool" and type(value).__module__ == "numpy" and type(value).__name__ in ("bool", "bool_"):
                # numpy's bool, from a tuning script
                setattr(self, field.name, bool(value))
                continue
            if kinds and (not isinstance(value, kinds) or (isinstance(value, bool) and field.type != "bool")):
                raise ValueError(
                    f"pipeline setting {field.name} must be {_FIELD_NAMES[str(field.type)]}, got {value!r}"
                )
        if self.stop_after not in STEPS:
            raise ValueError(f"unknown stop_after {self.stop_after!r}; valid: {', '.join(STEPS)}")
        from .volume import SIMILARITY_KINDS  # local: keeps this module free of torch at import time

        if self.similarity not in SIMILARITY_KINDS:
            raise ValueError(f"unknown similarity {self.similarity!r}; valid: {', '.join(sorted(SIMILARITY_KINDS))}")
        for name in ("cbca_i1", "cbca_i2", "cbca_l1"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if isinstance(self.shift_radius, bool) or not isinstance(self.shift_radius, int) or self.shift_radius < 0:
            raise ValueError(f"shift_radius must be an int >= 0 (0: off), got {self.shift_radius!r}")
        if isinstance(self.asw_radius, bool) or not isinstance(self.asw_radius, int) or self.asw_radius < 1:
            raise ValueError(f"asw_radius must be an int >= 1, got {self.asw_radius!r}")
        for name in ("asw_gamma_color", "asw_gamma_distance"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.median_size < 1 or self.median_size % 2 == 0:
            raise ValueError(f"median_size must be odd and positive, got {self.median_size}")
        if self.blur_sigma <= 0:
            raise ValueError(f"blur_sigma must be > 0, got {self.blur_sigma}")
        if self.backend not in BACKENDS:  # numba's presence is checked where it runs (check_backend)
            raise ValueError(f"unknown backend {self.backend!r}; valid: {', '.join(BACKENDS)}")
        if self.disparity_chunk < 1:
            raise ValueError(f"disparity_chunk must be >= 1, got {self.disparity_chunk}")

    def runs(self, step: str) -> bool:
        """Whether ``step`` (one of :data:`STEPS`) is reached before ``stop_after``."""
        return STEPS.index(step) <= STEPS.index(self.stop_after)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> PipelineConfig:
        """Build from a mapping; unknown keys raise ValueError listing the valid ones."""
        valid = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - valid)
        if unknown:
            raise ValueError(f"unknown pipeline setting(s) {unknown}; valid: {', '.join(sorted(valid))}")
        return cls(**values)

    @classmethod
    def from_yaml(cls, path: str | Path) -> PipelineConfig:
        """Read a flat YAML mapping of fields (e.g. ``configs/pipeline/kitti2015.yaml``)."""
        import yaml  # optional heavy import (PyYAML comes with lightning / jsonargparse)

        path = Path(path)
        try:
            values = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError as err:
            raise ValueError(f"{path}: not valid YAML: {err}") from err
        if not isinstance(values, dict):
            raise ValueError(f"{path}: expected a mapping of pipeline settings, got {type(values).__name__}")
        return cls.from_dict(values)

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> PipelineConfig:
        """MC-CNN fst's published settings for ``kitti2012``, ``kitti2015`` or ``middlebury`` (``_ext`` sets
        map to their base set); ``middlebury_asw`` adds adaptive support weights before Middlebury's, and
        ``middlebury_shift_asw`` shiftable windows (radius 5) before those: both deprecated (a ``FutureWarning``,
        :data:`DEPRECATED_PRESETS` says why)."""
        base = name[: -len("_ext")] if name.endswith("_ext") else name
        if base not in PRESETS:
            raise ValueError(f"unknown pipeline preset {name!r}; valid: {', '.join(sorted(PRESETS))}")
        if base in DEPRECATED_PRESETS:
            warnings.warn(
                f"pipeline preset {name!r} is deprecated and will be removed in ssdm 0.2.0 unless a validation-pool "
                f"decision keeps it: {DEPRECATED_PRESETS[base]} (docs/results.md). Its steps stay settings of a "
                "pipeline YAML (asw: true, shift_radius: 5)",
                FutureWarning,
                stacklevel=2,
            )
        return cls.from_dict({**PRESETS[base], **overrides})


# MC-CNN fst (jzbontar/mc-cnn main.lua; REFERENCE.md): aggregation off (L1 0, iterations 0 / 0). MC-CNN ran
# the left-right check on KITTI only; its Middlebury evaluation used the left view alone.
PRESETS: dict[str, dict[str, Any]] = {
    "kitti2012": dict(
        aggregation=False, sgm=True, pi1=4.0, pi2=55.72, q1=3.0, q2=2.5, alpha1=1.5, tau_so=0.02,
        lr_check=True, blur_sigma=7.74, blur_t=5.0,
    ),
    "kitti2015": dict(
        aggregation=False, sgm=True, pi1=2.3, pi2=18.38, q1=3.0, q2=2.0, alpha1=1.25, tau_so=0.08,
        lr_check=True, blur_sigma=4.64, blur_t=5.0,
    ),
    "middlebury": dict(
        aggregation=False, sgm=True, pi1=2.3, pi2=24.3, q1=4.0, q2=2.0, alpha1=1.5, tau_so=0.08,
        lr_check=False, blur_sigma=6.0, blur_t=2.0,
    ),
}  # fmt: skip
# Middlebury's with adaptive support weights first (not MC-CNN's): better on the three unseen Middlebury
# pairs, mixed on KITTI, where it has no preset (docs/pipeline.md, "Adaptive support weights")
PRESETS["middlebury_asw"] = dict(PRESETS["middlebury"], asw=True)
# and shiftable windows before them, radius 5 (the 11x11 patch's half-side): better again on the three unseen
# Middlebury pairs; before KITTI's preset they made three of four KITTI pairs worse (docs/results.md)
PRESETS["middlebury_shift_asw"] = dict(PRESETS["middlebury_asw"], shift_radius=5)
# Both were chosen on three pairs (twelfth session). Judged on the indoor pool on 2026-12-25 by a rule written before
# the runs (an option stays offered only if, added to the shipped mccnn_fst_mb's own settings, it lowers the pool's
# mean after the pipeline and costs no pair more than 0.5 points), neither holds (docs/results.md, "Adaptive support
# weights and shiftable windows on the indoor pool").
DEPRECATED_PRESETS: dict[str, str] = {
    "middlebury_asw": "on the indoor pool it leaves the error after the pipeline at 6.15% (venus 1.13 -> 0.55, "
    "Monopoly 10.11 -> 11.95)",
    "middlebury_shift_asw": "on the indoor pool it raises the error after the pipeline from 6.15% to 7.08%, 7 of 11 "
    "pairs worse by more than 0.5 points",
}


def load_pipeline_config(name_or_path: str | Path, weights: str | None = None, **overrides: Any) -> PipelineConfig:
    """A preset name (``"kitti2015"``) or the path of a YAML file (``"configs/pipeline/kitti2015.yaml"``).

    ``weights``: the name of shipped weights (``zoo.list_pretrained()``) whose own settings for this preset
    (``zoo.pipeline_settings``: chosen for them on the validation pool) replace the preset's; a YAML file, a name
    that is no shipped weights (a checkpoint path) or None leaves the preset as published."""
    text = str(name_or_path)
    if text.endswith((".yaml", ".yml")):
        return dataclasses.replace(PipelineConfig.from_yaml(text), **overrides)
    import zoo  # local: keeps this module free of torch at import time

    own = zoo.pipeline_settings(str(weights), text) if weights is not None and str(weights) in zoo.PRETRAINED else {}
    return PipelineConfig.preset(text, **{**own, **overrides})
