"""The whole MC-CNN post-processing, from similarity volumes to a refined disparity."""

from __future__ import annotations

import torch

from .aggregation import adaptive_support, cbca, cross, shiftable_windows
from .config import PipelineConfig
from .refine import bilateral_filter, fill_mismatches, fill_occlusions, lr_check, median_filter, subpixel
from .sgm import aggregate_similarity, disparity_innermost, padded_disparities, sgm, use_numba
from .volume import check_image, check_volume, cost_from_similarity, right_volume_from_left

__all__ = ["run_pipeline", "aggregate_view", "PipelineWorkspace"]


class PipelineWorkspace:
    """Scratch volumes of :func:`run_pipeline` kept from one call to the next (images of one size): the
    compiled SGM works in two float32 ``(B, H, W, D+1)`` volumes, and fresh memory costs its first touch
    (about 0.1 s per 400 MB on a typical machine, up to 1 s on a VM that hands pages back to its host).
    ``ssdm test`` / ``predict`` keep one for a loop over images and :meth:`clear` it at the end; without
    one each call allocates its own. ``ssdm_lightning.disparity`` and ``ssdm predict`` also keep the similarity
    volume's buffer in it (``"similarity"``), as do ``ssdm test`` and fit's evaluation with the pipeline."""

    def __init__(self) -> None:
        self._buffers: dict[str, torch.Tensor] = {}

    def get(self, name: str, shape: tuple[int, ...]) -> torch.Tensor:
        """The float32 CPU buffer ``name`` of ``shape`` (a new one where the shape changed)."""
        buffer = self._buffers.get(name)
        if buffer is None or tuple(buffer.shape) != tuple(shape):
            self._buffers.pop(name, None)  # free the old one before allocating its successor
            buffer = self._buffers[name] = torch.empty(shape)
        return buffer

    def clear(self) -> None:
        """Free the buffers."""
        self._buffers.clear()


def aggregate_view(
    cost: torch.Tensor, ref_image: torch.Tensor, other_image: torch.Tensor, config: PipelineConfig, sign: int
) -> torch.Tensor:
    """cbca1 -> SGM -> cbca2 on one view's cost volume, as far as ``config`` enables and ``stop_after`` allows.

    Args:
        cost: ``(B, D+1, H, W)`` finite costs of the reference view.
        ref_image, other_image: ``(B, 1, H, W)``.
        sign: -1 for the left view (match at ``x - d``), +1 for the right view (match at ``x + d``).
    """
    if config.aggregation and (config.cbca_i1 or config.cbca_i2):
        cross_ref = cross(ref_image, config.cbca_l1, config.cbca_tau1)
        cross_oth = cross(other_image, config.cbca_l1, config.cbca_tau1)
    if config.aggregation and config.runs("cbca1"):
        for _ in range(config.cbca_i1):
            cost = cbca(cost, cross_ref, cross_oth, sign, config.disparity_chunk)
    if config.sgm and config.runs("sgm"):
        cost = sgm(
            cost, ref_image, other_image, config.pi1, config.pi2, config.q1, config.q2, config.alpha1,
            config.tau_so, sign, backend=config.backend,
        )  # fmt: skip
    if config.aggregation and config.runs("cbca2"):
        for _ in range(config.cbca_i2):
            cost = cbca(cost, cross_ref, cross_oth, sign, config.disparity_chunk)
    return cost


@torch.no_grad()
def run_pipeline(
    similarity_left: torch.Tensor,
    similarity_right: torch.Tensor | None,
    left_image: torch.Tensor,
    right_image: torch.Tensor,
    config: PipelineConfig | None = None,
    workspace: PipelineWorkspace | None = None,
    details: dict | None = None,
) -> torch.Tensor:
    """MC-CNN's stereo method after the network: aggregation, SGM, left-right check, refinement.

    Order (MC-CNN's ``stereo_predict``): cbca1, SGM, cbca2, WTA, left-right check with occlusion then
    mismatch filling, sub-pixel parabola, median, bilateral; adaptive support weights before all of them
    where ``config.asw`` is on, and shiftable windows before those where ``config.shift_radius`` is set
    (neither is MC-CNN's). The similarity becomes a cost with
    ``config.similarity`` (see :mod:`ssdm_lightning.pipeline.volume`).

    Args:
        similarity_left: ``(B, D+1, H, W)`` similarities of the left view (``StereoMetric.cost_volume``):
            ``[b, d, y, x] = S(left(y, x), right(y, x - d))``, ``-inf`` where ``x < d``.
        similarity_right: ``(B, D+1, H, W)`` of the right view, ``[b, d, y, x] = S(left(y, x + d), right(y, x))``;
            None derives it from the left one (:func:`right_volume_from_left`). Used by the LR check only.
        left_image, right_image: ``(B, 1, H, W)`` gray, MC-CNN-normalised (zero mean, unit std per image,
            as ``pair_to_sample`` gives): ``tau_so`` and ``cbca_tau1`` are in those units.
        config: settings; ``PipelineConfig()`` (KITTI 2015 fst values) by default.
        workspace: scratch volumes to reuse across calls (:class:`PipelineWorkspace`); None allocates.
        details: a dict to receive ``"labels"`` ``(B, H, W)`` uint8 (:func:`lr_check` of the aggregated
            left and right WTA disparities, computed even where ``config.lr_check`` is off, which then only
            skips the fills). None: nothing extra is computed.

    Returns:
        ``(B, H, W)`` float32 disparity on the input's device.

    Example:
        >>> vol = torch.rand(1, 5, 8, 12); img = torch.randn(1, 1, 8, 12)
        >>> run_pipeline(vol, None, img, img, PipelineConfig.preset("kitti2015")).shape
        torch.Size([1, 8, 12])
    """
    config = PipelineConfig() if config is None else config
    check_volume(similarity_left, "similarity_left")
    check_image(left_image, similarity_left, "left_image")
    check_image(right_image, similarity_left, "right_image")
    if similarity_right is not None and similarity_right.shape != similarity_left.shape:
        raise ValueError(
            f"similarity_right {tuple(similarity_right.shape)} differs from similarity_left "
            f"{tuple(similarity_left.shape)}"
        )
    left_image = left_image.float()
    right_image = right_image.float()
    if config.shift_radius and config.runs("shift"):
        similarity_left = shiftable_windows(similarity_left, config.shift_radius)
        if similarity_right is not None:
            similarity_right = shiftable_windows(similarity_right, config.shift_radius)
    if config.asw and config.runs("asw"):
        support = (config.asw_radius, config.asw_gamma_color, config.asw_gamma_distance)
        similarity_left = adaptive_support(similarity_left, left_image, right_image, *support, sign=-1)
        if similarity_right is not None:
            similarity_right = adaptive_support(similarity_right, right_image, left_image, *support, sign=1)
    ndisp = similarity_left.shape[1]
    use_lr = config.lr_check and config.runs("occlusion")
    want_right = use_lr or details is not None
    cbca_on = config.aggregation and (
        (config.cbca_i1 and config.runs("cbca1")) or (config.cbca_i2 and config.runs("cbca2"))
    )
    if config.sgm and config.runs("sgm") and not cbca_on and use_numba(similarity_left.device, config.backend):
        # The compiled SGM reads the similarities directly and gives the argmin with the costs; the right
        # view goes first, so that only its disparity is kept while the left view is aggregated.
        params = (config.pi1, config.pi2, config.q1, config.q2, config.alpha1, config.tau_so)
        similarity_left = disparity_innermost(similarity_left)  # one copy for the three passes, where one is needed
        if similarity_right is not None:
            similarity_right = disparity_innermost(similarity_right)
        batch, _, height, width = similarity_left.shape
        shape = (batch, height, width, ndisp)
        buffer = torch.empty(shape) if workspace is None else workspace.get("sums", shape)  # both views'
        costs_shape = (height, width, padded_disparities(ndisp))  # each view's costs in turn, padded for the scans
        costs = None if workspace is None else workspace.get("costs", costs_shape)
        if want_right:
            right_given = similarity_right is not None
            _, disp_right = aggregate_similarity(
                similarity_right if right_given else similarity_left, right_image, left_image, params,
                config.similarity, 1, not right_given, config.backend, buffer, with_costs=False, costs_buffer=costs,
            )  # fmt: skip
            disp_right = disp_right.float()
        cost_left, disp = aggregate_similarity(
            similarity_left, left_image, right_image, params, config.similarity, -1, False, config.backend, buffer,
            costs_buffer=costs,
        )  # fmt: skip
        disp = disp.float()
    else:
        cost_left = aggregate_view(
            cost_from_similarity(similarity_left, config.similarity), left_image, right_image, config, -1
        )
        disp = cost_left.argmin(dim=1).float()
        if want_right:
            if similarity_right is None:
                similarity_right = right_volume_from_left(similarity_left)
            cost_right = aggregate_view(
                cost_from_similarity(similarity_right, config.similarity), right_image, left_image, config, 1
            )
            disp_right = cost_right.argmin(dim=1).float()
            del cost_right
    if want_right:
        labels = lr_check(disp, disp_right, ndisp, config.lr_threshold)
        if details is not None:
            details["labels"] = labels
    if use_lr:
        if config.fill_occlusions:
            disp = fill_occlusions(disp, labels)
        if config.fill_mismatches and config.runs("mismatch"):
            disp = fill_mismatches(disp, labels, backend=config.backend)
    if config.subpixel and config.runs("subpixel"):
        disp = subpixel(disp, cost_left)
    if config.median and config.runs("median"):
        disp = median_filter(disp, config.median_size, backend=config.backend)
    if config.bilateral and config.runs("bilateral"):
        disp = bilateral_filter(disp, config.blur_sigma, config.blur_t, backend=config.backend)
    return disp
