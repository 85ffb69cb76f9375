"""CONTRASTIVE-DP (paper eq. contrastive_dp): the DP path's matches against the best non-neighbours."""

from __future__ import annotations

import torch

from ._band import box_neighbourhood, check_band, column_band, column_index
from ._common import check_int, check_margin, hinge_sum
from .base import Strategy, StrategyOutput
from .dp import BACKENDS, max_mean_path

__all__ = ["ContrastiveDP", "contrastive_dp_loss", "occluded_cells"]


def occluded_cells(path: torch.Tensor, occlusion_length: int) -> torch.Tensor:
    """Path cells that lie on a horizontal or vertical segment of more than ``occlusion_length`` cells.

    A monotone path's cells in one dense row are consecutive (a horizontal segment: ``k`` right moves join
    ``k + 1`` cells) and so are its cells in one column (a vertical segment of down moves); diagonal moves
    change both. Every cell of a segment of more than ``t_occ`` cells counts, its two end cells included,
    i.e. a cell is occluded when its row or its column holds more than ``t_occ`` path cells (the original
    code's rule). With the default t_occ = 1 any horizontal or vertical move drops the cells it joins.

    Args:
        path: bool ``(B, W, D+1)``.
        occlusion_length: t_occ >= 1.

    Returns:
        bool ``(B, W, D+1)``, a subset of ``path``.
    """
    batch, width, n_disp = path.shape
    per_row = path.sum(dim=2)  # (B, W) by i
    per_col = column_band(path, False).sum(dim=2)  # (B, W) by j
    j = column_index(width, n_disp, path.device).clamp(min=0)
    crowded = (per_row[:, :, None] > occlusion_length) | (per_col[:, j] > occlusion_length)
    return path & crowded


def contrastive_dp_loss(
    sim: torch.Tensor,
    path: torch.Tensor,
    margin: float = 0.2,
    suppression_radius: int = 2,
    occlusion_length: int = 1,
) -> StrategyOutput:
    """CONTRASTIVE-DP loss for a given path.

    For each kept (non-occluded) path cell (i, j): ``max(0, mu - S_ij + max_k S~_ik)`` plus
    ``max(0, mu - S_ij + max_l S~_lj)``, where ``S~`` is ``S`` with a ``(2 t_sup + 1)^2`` box around every
    path cell (dense coordinates) set to ``-inf``. A row or column whose ``S~`` maximum is ``-inf`` gives no
    term. Both sums are divided by the number of kept cells of the whole batch (the original code divided
    the gradients by the number of comparisons); no kept cell gives loss 0.

    Args:
        sim: S(r, +) ``(B, W, D+1)``.
        path: bool ``(B, W, D+1)`` (e.g. :func:`max_mean_path` of ``sim``).

    Returns:
        loss and diagnostics ``path``, ``kept`` (bool ``(B, W, D+1)``), ``occluded_share``, ``loss_rows``,
        ``loss_cols``, ``path_similarity`` (mean S on the path) (0-dim).
    """
    check_band(sim)
    if path.shape != sim.shape or path.dtype != torch.bool:
        raise ValueError(f"path: expected a bool tensor of shape {tuple(sim.shape)}, got {path.dtype} {tuple(path.shape)}")
    batch, width, n_disp = sim.shape
    path = path.to(sim.device)
    occluded = occluded_cells(path, occlusion_length)
    kept = path & ~occluded
    masked = sim.masked_fill(box_neighbourhood(path, suppression_radius), float("-inf"))
    row_neg = masked.amax(dim=2)[:, :, None].expand(batch, width, n_disp)
    j = column_index(width, n_disp, sim.device).clamp(min=0)
    col_neg = column_band(masked).amax(dim=2)[:, j]  # (B, W, D+1): max_l S~_{l, i-d} of each cell
    n_kept = kept.sum().clamp(min=1)
    loss_rows = hinge_sum(margin, sim, row_neg, kept & torch.isfinite(row_neg)) / n_kept
    loss_cols = hinge_sum(margin, sim, col_neg, kept & torch.isfinite(col_neg)) / n_kept
    n_path = path.sum()
    zero = torch.zeros((), dtype=sim.dtype, device=sim.device)
    diagnostics = {
        "path": path,
        "kept": kept,
        "occluded_share": (occluded.sum() / n_path.clamp(min=1)).to(sim.dtype),
        "loss_rows": loss_rows.detach(),
        "loss_cols": loss_cols.detach(),
        "path_similarity": torch.where(path, sim.detach(), zero).sum() / n_path.clamp(min=1),
    }
    return StrategyOutput(loss_rows + loss_cols, diagnostics)


class ContrastiveDP(Strategy):
    """CONTRASTIVE-DP: matches from the exact maximum-mean path (continuity, ordering), occluded segments
    dropped, each match pushed above the best cell outside its ``t_sup`` neighbourhood in its row and column.

    Args:
        margin: mu >= 0.
        suppression_radius: t_sup >= 0 (dense pixels).
        occlusion_length: t_occ >= 1 (see :func:`occluded_cells`).
        backend: DP backend, see :func:`max_mean_path`.
    """

    def __init__(
        self, margin: float = 0.2, suppression_radius: int = 2, occlusion_length: int = 1, backend: str = "auto"
    ) -> None:
        super().__init__()
        self.margin = check_margin(margin)
        self.suppression_radius = check_int("suppression_radius", suppression_radius, 0)
        # t_occ = 0 would drop every path cell
        self.occlusion_length = check_int("occlusion_length", occlusion_length, 1)
        if backend not in BACKENDS:
            raise ValueError(f"unknown backend {backend!r}; valid: {', '.join(BACKENDS)}")
        self.backend = backend

    def forward(self, sim_ref_pos, sim_ref_neg=None, sim_neg_pos=None, disparity=None, valid=None) -> StrategyOutput:
        check_band(sim_ref_pos)
        path = max_mean_path(sim_ref_pos.detach(), backend=self.backend)
        return contrastive_dp_loss(
            sim_ref_pos, path, self.margin, self.suppression_radius, self.occlusion_length
        )
