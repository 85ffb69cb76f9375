"""One call from Python: :func:`disparity` (a pair of images or paths to a disparity map) and
:func:`load_weights` (a shipped name, a parameter-free zoo model or an ``ssdm fit`` checkpoint)."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import torch

import zoo
from ssdm_lightning.inference.pair import PredictOptions, predict_pair, similarity_kind
from ssdm_lightning.inference.weights import metric_from_checkpoint
from ssdm_lightning.pipeline import PipelineWorkspace

ImageLike = str | Path | np.ndarray | torch.Tensor


def default_max_disparity(pipeline: str | None, width: int) -> int:
    """The disparity range searched when none is given: the KITTI datamodules' own for the KITTI presets (228
    for ``kitti2012``, 230 for ``kitti2015``, the paper's), else ``width // 4`` (both below ``width``)."""
    from datamodules.kitti import KITTI_LAYOUTS

    if pipeline is not None and str(pipeline).startswith("kitti"):
        release = "kitti2015" if str(pipeline).startswith("kitti2015") else "kitti2012"
        return min(KITTI_LAYOUTS[release].default_max_disparity, width - 1)
    return max(1, min(width // 4, width - 1))


def _gray(image: ImageLike, name: str) -> np.ndarray:
    """``(H, W)`` float32 gray from a path or an ``(H, W)`` / ``(H, W, 3)`` array (8 or 16 bit, or float)."""
    from datamodules.formats import read_gray
    from datamodules.pairs import to_gray

    if isinstance(image, (str, Path)):
        return read_gray(image)
    if isinstance(image, torch.Tensor):
        image = image.detach().cpu().numpy()
    if not isinstance(image, np.ndarray):
        raise TypeError(f"{name}: expected a path or an (H, W) / (H, W, 3) array, got {type(image).__name__}")
    if image.ndim not in (2, 3):
        raise ValueError(f"{name}: expected an (H, W) or (H, W, 3) image, got shape {image.shape}")
    if image.dtype == np.uint16:
        image = image.astype(np.float32) / 257.0  # as read_gray: the same scale as 8-bit files
    return to_gray(image, f"{name} image")


def check_image_size(metric: torch.nn.Module, shape: tuple[int, int], name: str) -> None:
    """``ValueError`` for an ``(H, W)`` image smaller than the metric's receptive field: every patch would be
    mostly padding, and its map noise that the mask half keeps (``fit`` refuses such a pair too)."""
    field = int(getattr(metric, "receptive_field", 1))
    if min(shape) < field:
        raise ValueError(
            f"{name}: the image is {shape[1]}x{shape[0]} (width x height), smaller than the receptive field "
            f"{field}x{field} of {zoo.metric_name(metric) if isinstance(metric, zoo.StereoMetric) else type(metric).__name__}: "
            "give larger images"
        )


def load_weights(weights: str | Path) -> tuple[torch.nn.Module, str]:
    """A metric in eval mode and its zoo name, from a shipped name (``zoo.list_pretrained()``), a zoo model
    without parameters (``"ad"``, ``"census"``) or an ``ssdm fit`` checkpoint file."""
    text = str(weights)
    if text in zoo.PRETRAINED:
        return zoo.pretrained(text), zoo.PRETRAINED[text].model
    if text in zoo.list_models():
        metric = zoo.get_model(text)
        if metric.trainable:
            raise ValueError(
                f"weights {text!r} names an untrained network; give shipped weights "
                f"({', '.join(zoo.list_pretrained())}) or a checkpoint file"
            )
        return metric.eval(), text
    if Path(text).is_dir():
        found = sorted(Path(text).rglob("*.ckpt"))
        hint = f" (it holds {len(found)}, e.g. {str(found[0])!r})" if found else ""
        raise ValueError(f"weights {text!r} is a folder: give a checkpoint file{hint} or a shipped name")
    if text.endswith(".ckpt"):
        if not Path(text).is_file():
            raise FileNotFoundError(f"checkpoint {text!r} does not exist")
        metric = metric_from_checkpoint(text)  # weights_only: a checkpoint holding code is refused, not run
        return metric, zoo.metric_name(metric)
    valid = zoo.list_pretrained() + [m for m in zoo.list_models() if not zoo.get_model(m).trainable]
    raise ValueError(f"unknown weights {text!r}; valid: {', '.join(valid)} or a .ckpt file")


@functools.lru_cache(maxsize=4)
def _shipped_metric(name: str, device: str) -> torch.nn.Module:
    """Shipped weights on ``device``, loaded once per process for :func:`disparity`: a stream of pairs does not read
    the file again each frame, and the onnxruntime towers' in-memory export (kept per loaded metric) is reused.
    Private: :func:`load_weights` returns a fresh copy, which a caller may train or change."""
    return load_weights(name)[0].to(device)


def disparity(
    left: ImageLike,
    right: ImageLike,
    weights: str | Path = "mccnn_fst_kitti",
    pipeline: str | None = "kitti2015",
    max_disparity: int | None = None,
    *,
    dense: bool = True,
    confidence_threshold: float = PredictOptions.confidence_threshold,
    device: str | torch.device | None = None,
    return_mask: bool = False,
    return_cost_volume: bool = False,
    band_rows: int | None = None,
    precision: str = "32",
    tower_backend: str = "torch",
    workspace: PipelineWorkspace | None = None,
) -> np.ndarray | tuple[np.ndarray, ...]:
    """Disparity map of one rectified pair, in one call (the numbers of ``ssdm predict``).

    Args:
        left, right: paths, or ``(H, W)`` gray / ``(H, W, 3)`` RGB arrays, uint8, uint16 or float (each image
            is normalised to zero mean, unit std, so the scale does not matter).
        weights: shipped weights (:func:`zoo.list_pretrained`: ``"mccnn_fst_kitti"`` for driving scenes,
            ``"mccnn_fst_mb"`` indoors, ...), ``"ad"`` / ``"census"``, or an ``ssdm fit`` checkpoint (``.ckpt``).
        pipeline: MC-CNN post-processing preset (``kitti2012``, ``kitti2015``, ``middlebury``; the deprecated
            ``middlebury_asw`` and ``middlebury_shift_asw`` add adaptive support weights and shiftable windows) or
            YAML file; with shipped ``weights`` a preset takes the settings chosen for them on the validation
            pool (``zoo.pipeline_settings``); None: winner-take-all.
        max_disparity: largest disparity searched; None: :func:`default_max_disparity`.
        dense: fill every pixel (see the module docstring); False: the preset's exact output.
        confidence_threshold: the mask's best / second-best cost ratio (:class:`PredictOptions`).
        device: ``"cpu"``, ``"cuda"``...; None: CUDA when available, else CPU.
        return_mask: also return the ``(H, W)`` bool validity mask.
        return_cost_volume: also return the ``(D+1, H, W)`` float32 similarity volume.
        band_rows: None: the whole image at once; N: bands of N rows, for images whose similarity volume
            does not fit in memory (:class:`PredictOptions`; a :class:`NotEnoughMemoryError` names a size
            that fits).
        precision: the towers' precision, ``"32"``, ``"bf16"`` or ``"auto"`` (bf16 autocast where the
            hardware computes it natively, else float32: :class:`PredictOptions`).
        tower_backend: ``"torch"``, ``"onnxruntime"`` or ``"auto"``: the engine of the towers on a CPU
            (:mod:`~ssdm_lightning.inference.onnx_towers`; torch where onnxruntime cannot run, said in one line).
        workspace: for a stream of frames of one size, one :class:`~ssdm_lightning.pipeline.PipelineWorkspace`
            given to every call: the similarity volume and the pipeline's two scratch volumes are kept from one
            call to the next (three times the similarity volume's memory, held until ``workspace.clear()``;
            the volume's buffer only where it is not returned) instead of allocated, whose first touch costs
            (about 0.1-0.3 s a volume of a KITTI pair on a 2-core CPU). None: each call allocates its own.

    Returns:
        ``(H, W)`` float32 disparity, or a tuple ``(disparity, mask[, cost_volume])`` / ``(disparity,
        cost_volume)`` as asked.

    Example:
        >>> from skimage.data import stereo_motorcycle
        >>> left, right, gt = stereo_motorcycle()
        >>> d, mask = disparity(left, right, "mccnn_fst_mb", "middlebury", max_disparity=64, device="cpu",
        ...                     return_mask=True)
        >>> d.shape, mask.dtype
        ((500, 741), dtype('bool'))
        >>> ok = mask & np.isfinite(gt)
        >>> float(np.mean(np.abs(d[ok] - gt[ok]) > 3)) < 0.05  # bad-3 on the pixels the mask keeps
        True
    """
    from datamodules.lines import pair_to_sample
    from datamodules.pairs import StereoPair, check_max_disparity
    from ssdm_lightning.pipeline import load_pipeline_config

    left_gray, right_gray = _gray(left, "left"), _gray(right, "right")
    if left_gray.shape != right_gray.shape:
        raise ValueError(f"left and right images differ in size: {left_gray.shape} vs {right_gray.shape}")
    width = left_gray.shape[1]
    if max_disparity is None:
        max_disparity = default_max_disparity(pipeline, width)
    # 16.9 is not 16 and True is not 1: an int or nothing (numpy ints pass), checked against the width
    max_disparity = check_max_disparity(max_disparity, width, "disparity()")
    device = torch.device(device if device is not None else ("cuda" if torch.cuda.is_available() else "cpu"))
    # a checkpoint file may change between calls; shipped weights cannot
    if str(weights) in zoo.PRETRAINED:
        metric = _shipped_metric(str(weights), str(device))
    else:
        metric = load_weights(weights)[0].to(device)
    check_image_size(metric, left_gray.shape, "disparity()")
    kind = similarity_kind(metric)
    # shipped weights carry the settings chosen for them on the validation pool (zoo.pipeline_settings)
    config = None if pipeline is None else load_pipeline_config(pipeline, weights=str(weights), similarity=kind)
    options = PredictOptions(
        dense=dense,
        confidence_threshold=confidence_threshold,
        band_rows=band_rows,
        precision=precision,
        tower_backend=tower_backend,
    )
    sample = pair_to_sample(StereoPair("pair", left_gray, right_gray, int(max_disparity)))
    result = predict_pair(
        metric, sample["left"][None].to(device), sample["right"][None].to(device), int(max_disparity), config,
        options, kind, workspace, keep_volume=return_cost_volume,
    )  # fmt: skip
    out: list[np.ndarray] = [result.disparity[0].cpu().numpy()]
    if return_mask:
        out.append(result.mask[0].cpu().numpy())
    if return_cost_volume:
        out.append(result.cost_volume[0].float().cpu().numpy())
    return out[0] if len(out) == 1 else tuple(out)
