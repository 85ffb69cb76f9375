"""The compiled path of the winner-take-all maps and of the mask's confidence ratio
(:mod:`.numba_wta`), for :func:`~ssdm_lightning.evaluation.metrics.wta_disparity`,
:func:`~ssdm_lightning.evaluation.metrics.right_wta_disparity` and
:func:`~ssdm_lightning.inference.pair.cost_ratio`, which keep their torch code for CUDA and for a CPU
without numba, and give the same values either way.
"""

from __future__ import annotations

import numpy as np
import torch

from ssdm_lightning.system.accelerator import use_numba

from .kernels import ready_kernels
from .sgm import _numpy_cells, in_kernel_layout  # the compiled SGM's cells, as these kernels read them
from .volume import PERFECT_COST, SIMILARITY_KINDS

__all__ = ["compiled_volume", "compiled_wta", "compiled_cost_ratio"]


def compiled_volume(volume: torch.Tensor, backend: str) -> list[np.ndarray] | None:
    """Per batch item, the ``(H, W, D+1)`` cells of ``volume`` ``(B, D+1, H, W)`` as C-contiguous float32
    numpy arrays for the compiled kernels, or None where ``backend`` means torch.

    ``"auto"`` takes the kernels only where the cells are a view (a float32 CPU volume, disparity innermost:
    every zoo metric's); a copy of the volume would cost more memory than the torch path's row blocks.
    ``"numba"`` copies where it must (CUDA volumes come back to the CPU)."""
    if not use_numba(volume.device, backend):
        return None
    if backend == "auto" and not in_kernel_layout(volume):
        return None
    view = volume.detach().permute(0, 2, 3, 1)
    return [_numpy_cells(view[b]) for b in range(volume.shape[0])]


def _cost_map(kind: str) -> tuple[np.float32, np.float32]:
    """A similarity's cost as ``s * scale + offset``, with the perfect match's cost shifted to 0 (the
    ratio's costs, :func:`~ssdm_lightning.inference.pair.cost_ratio`)."""
    offset, scale = SIMILARITY_KINDS[kind]
    return np.float32(scale), np.float32(offset - PERFECT_COST[kind])


def compiled_wta(
    volume: torch.Tensor, with_right: bool = True, kind: str | None = None, backend: str = "auto"
) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None] | None:
    """The left view's WTA disparity ``(B, H, W)`` float32 of a similarity volume ``(B, D+1, H, W)``, the
    right view's (``with_right``) and the cost ratio at the left one (``kind``: its similarity kind), in one
    compiled pass over the cells; None where the backend is torch (:func:`compiled_volume`)."""
    cells = compiled_volume(volume, backend)
    if cells is None:
        return None
    kernel = ready_kernels().wta_maps
    batch, _, height, width = volume.shape
    left = torch.empty((batch, height, width), dtype=torch.int32)
    right = torch.empty_like(left) if with_right else None
    ratio = torch.empty((batch, height, width), dtype=torch.float32) if kind is not None else None
    scale, offset = _cost_map(kind) if kind is not None else (np.float32(0.0), np.float32(0.0))
    unused = np.empty((height, width), dtype=np.float32)  # the outputs a call does not ask for
    for b, c in enumerate(cells):
        kernel(c, c.view(np.int32), with_right, kind is not None, scale, offset, left[b].numpy(),
               right[b].numpy() if right is not None else unused.view(np.int32),
               ratio[b].numpy() if ratio is not None else unused)  # fmt: skip
    device = volume.device
    return (
        left.float().to(device),
        right.float().to(device) if right is not None else None,
        ratio.to(device) if ratio is not None else None,
    )


def compiled_cost_ratio(
    volume: torch.Tensor, chosen: torch.Tensor, kind: str, backend: str = "auto"
) -> torch.Tensor | None:
    """The cost ratio ``(B, H, W)`` float32 of ``volume`` ``(B, D+1, H, W)`` at ``chosen`` ``(B, H, W)``
    integer disparities in ``[0, D]``; None where the backend is torch (:func:`compiled_volume`)."""
    cells = compiled_volume(volume, backend)
    if cells is None:
        return None
    kernel = ready_kernels().cost_ratios
    scale, offset = _cost_map(kind)
    index = chosen.detach().cpu().long().contiguous()
    ratio = torch.empty(index.shape, dtype=torch.float32)
    for b, c in enumerate(cells):
        kernel(c, c.view(np.int32), index[b].numpy(), scale, offset, ratio[b].numpy())
    return ratio.to(volume.device)
