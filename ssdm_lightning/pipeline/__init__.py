"""MC-CNN's stereo post-processing on similarity volumes ``(B, D+1, H, W)``: cross-based cost aggregation,
semi-global matching, adaptive support weights (optional, before all of them), left-right check, sub-pixel, median and bilateral refinement (vectorised torch,
CPU and CUDA; compiled numba kernels on CPU when numba is installed, :mod:`.kernels`). Entry point:
:func:`run_pipeline` with a :class:`PipelineConfig`."""

from .aggregation import adaptive_support, cbca, cross, shiftable_windows
from .config import PRESETS, STEPS, PipelineConfig, load_pipeline_config
from .refine import (
    CORRECT,
    MISMATCH,
    OCCLUSION,
    bilateral_filter,
    fill_mismatches,
    fill_occlusions,
    lr_check,
    median_filter,
    subpixel,
)
from .run import PipelineWorkspace, aggregate_view, run_pipeline
from .sgm import sgm
from .volume import SIMILARITY_KINDS, cost_from_similarity, right_volume_from_left

__all__ = [
    "PipelineConfig",
    "PRESETS",
    "STEPS",
    "load_pipeline_config",
    "run_pipeline",
    "PipelineWorkspace",
    "aggregate_view",
    "cost_from_similarity",
    "right_volume_from_left",
    "SIMILARITY_KINDS",
    "adaptive_support",
    "shiftable_windows",
    "cross",
    "cbca",
    "sgm",
    "lr_check",
    "fill_occlusions",
    "fill_mismatches",
    "subpixel",
    "median_filter",
    "bilateral_filter",
    "CORRECT",
    "OCCLUSION",
    "MISMATCH",
]
