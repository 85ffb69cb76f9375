"""CONTRASTIVE-DP (paper eq. contrastive_dp): the DP path's matches against the best non-neighbours."""

from __future__ import annotations

import warnings

import torch
import torch.nn.functional as F

from ssdm_lightning.system.accelerator import BACKENDS

from ._band import box_neighbourhood, check_band, column_band, column_index
from ._common import StrategyArgumentError, check_int, check_margin, hinge_sum
from ._maxima import band_maxima
from .base import Strategy, StrategyOutput
from .dp import max_mean_path, path_rows, solve_max_mean_path
from .terms import HingeTerms, TermSet, mean_weights, single

__all__ = ["ContrastiveDP", "contrastive_dp_loss", "contrastive_dp_terms", "foreground_edge_rows", "occluded_cells"]

_FAR = 1 << 30  # a column or row index beyond any image


def _window_min(x: torch.Tensor, radius: int) -> torch.Tensor:
    """Minimum over ``[k - radius, k + radius]`` along the last dim of an int64 ``(B, W)``."""
    return -_window_max(-x, radius)


def _window_max(x: torch.Tensor, radius: int) -> torch.Tensor:
    if radius == 0:
        return x
    # max_pool1d on float64 is exact for these integers (all below 2**31)
    pooled = F.max_pool1d(F.pad(x.double()[:, None], (radius, radius), value=-float(_FAR)), 2 * radius + 1, 1)
    return pooled[:, 0].long()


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


def foreground_edge_rows(d_min: torch.Tensor, edge_radius: int, edge_jump: int = 2) -> torch.Tensor:
    """Rows of a path on the foreground side of one of its depth jumps: those whose disparity exceeds the
    lowest disparity the path takes within ``edge_radius`` rows either way by ``edge_jump`` or more.

    Near a depth edge a window that straddles it matches at the foreground's disparity, and the path, found
    with the same metric, follows it: its matches just inside the high-disparity side of a jump are often
    background pixels labelled with the foreground's disparity (on the disjoint Middlebury row's test pairs,
    19-63% of them with radius 5 and jump 2, against 0.4-3.7% for the other kept matches:
    ``benchmarks/dp_labels.py``). Training on them teaches the metric its own fattened edges; training
    without them (16 minutes side by side, docs/strategies.md) did not measurably unteach it.

    Args:
        d_min: int ``(B, W)``, each dense row's lowest path disparity, ``-1`` where the path does not pass
            (:func:`~ssdm_lightning.strategies.dp.path_rows`).
        edge_radius: rows either way (0: no row, since a row never exceeds itself).
        edge_jump: the disparity step, >= 1.

    Returns:
        bool ``(B, W)``.
    """
    d_min = d_min.long()
    has = d_min >= 0
    lowest = _window_min(torch.where(has, d_min, _FAR), edge_radius)
    return has & (d_min - lowest >= edge_jump)


def contrastive_dp_loss(
    sim: torch.Tensor,
    path: torch.Tensor,
    margin: float = 0.2,
    suppression_radius: int = 2,
    occlusion_length: int = 1,
    edge_radius: int = 0,
    edge_jump: int = 2,
) -> StrategyOutput:
    """CONTRASTIVE-DP loss for a given path.

    For each kept (non-occluded) path cell (i, j): ``max(0, mu - S_ij + max_k S~_ik)`` plus
    ``max(0, mu - S_ij + max_l S~_lj)``, where ``S~`` is ``S`` with a ``(2 t_sup + 1)^2`` box around every
    path cell (dense coordinates) set to ``-inf``. A row or column whose ``S~`` maximum is ``-inf`` gives no
    term. Both sums are divided by the number of kept cells of the whole batch (the original code divided
    the gradients by the number of comparisons); no kept cell gives loss 0. With ``edge_radius`` > 0 the
    cells of :func:`foreground_edge_rows` are not kept either (they still bound the negatives' boxes).

    Args:
        sim: S(r, +) ``(B, W, D+1)``.
        path: bool ``(B, W, D+1)`` (e.g. :func:`max_mean_path` of ``sim``).
        edge_radius, edge_jump: see :func:`foreground_edge_rows` (0: the paper's rule).

    Returns:
        loss and diagnostics ``path``, ``kept`` (bool ``(B, W, D+1)``), ``occluded_share``, ``loss_rows``,
        ``loss_cols``, ``path_similarity`` (mean S on the path) (0-dim).
    """
    check_band(sim)
    if path.shape != sim.shape or path.dtype != torch.bool:
        raise ValueError(
            f"path: expected a bool tensor of shape {tuple(sim.shape)}, got {path.dtype} {tuple(path.shape)}"
        )
    batch, width, n_disp = sim.shape
    path = path.to(sim.device)
    occluded = occluded_cells(path, occlusion_length)
    kept = path & ~occluded
    if edge_radius:
        kept &= ~foreground_edge_rows(path_rows(path)[0], edge_radius, edge_jump)[:, :, None]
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


@torch.no_grad()
def contrastive_dp_terms(
    sim: torch.Tensor,
    margin: float = 0.2,
    suppression_radius: int = 2,
    occlusion_length: int = 1,
    backend: str = "auto",
    edge_radius: int = 0,
    edge_jump: int = 2,
) -> HingeTerms:
    """The cells :func:`contrastive_dp_loss` reads on the max-mean path of ``sim``, found from the path's
    rows alone (no ``(B, W, D+1)`` mask or neighbourhood is built).

    A monotone path's cells in a row are one run of columns, and in a column one run of rows. So the
    ``(2 t_sup + 1)^2`` boxes around the path cut from row i exactly the columns ``[j_min - t, j_max + t]``
    of the path cells in rows ``i - t .. i + t``, and from column j the rows ``[i_min - t, i_max + t]`` of
    the path cells in columns ``j - t .. j + t``: one excluded interval per row and per column, for
    :func:`band_maxima`. Occlusions follow from the runs' lengths as in :func:`occluded_cells`.
    """
    check_band(sim)
    batch, width, n_disp = sim.shape
    dev = sim.device
    t = suppression_radius
    solved = solve_max_mean_path(sim, backend, want_mask=False, want_rows=True)
    d_min, d_max = (x.long() for x in solved.rows)  # (B, W), -1 where the path leaves a row out
    has = d_min >= 0
    i = torch.arange(width, device=dev).expand(batch, width)
    # each row's run of columns [j_lo, j_hi]; rows the path misses lie before its start (-1 keeps both sorted)
    j_lo = torch.where(has, i - d_max, -1)
    j_hi = torch.where(has, i - d_min, -1)
    # each column's run of rows [i_lo, i_hi]: the first row reaching it, the last row starting at or before it
    j = i
    i_lo = torch.searchsorted(j_hi.contiguous(), j.contiguous(), side="left")
    i_hi = torch.searchsorted(j_lo.contiguous(), j.contiguous(), side="right") - 1
    col_has = has.any(dim=1, keepdim=True) & (j <= j_hi[:, -1:])
    # excluded intervals (in d) of every row and column
    j_min = _window_min(torch.where(has, j_lo, _FAR), t)
    j_max = _window_max(torch.where(has, j_hi, -_FAR), t)
    i_min = _window_min(torch.where(col_has, i_lo, _FAR), t)
    i_max = _window_max(torch.where(col_has, i_hi, -_FAR), t)
    row_v, row_d, col_v, col_d = band_maxima(sim, i - j_max - t, i - j_min + t, i_min - t - j, i_max + t - j)
    # the path's cells, row by row
    counts = torch.where(has, d_max - d_min + 1, 0).reshape(-1)
    line, row = (
        torch.div(torch.arange(batch * width, device=dev), width, rounding_mode="floor"),
        torch.arange(batch * width, device=dev) % width,
    )
    line, row = line.repeat_interleave(counts), row.repeat_interleave(counts)
    starts = torch.cumsum(counts, 0) - counts
    step = torch.arange(int(counts.sum()), device=dev) - starts.repeat_interleave(counts)
    d = d_min[line, row] + step
    col = row - d
    occluded = (counts.reshape(batch, width)[line, row] > occlusion_length) | (
        (i_hi - i_lo + 1)[line, col] > occlusion_length
    )
    kept = ~occluded
    if edge_radius:
        kept &= ~foreground_edge_rows(d_min, edge_radius, edge_jump)[line, row]
    n_path, n_kept = len(line), int(kept.sum())
    line_k, i_k, d_k, j_k = line[kept], row[kept], d[kept], col[kept]
    by_row = torch.isfinite(row_v[line_k, i_k])
    by_col = torch.isfinite(col_v[line_k, j_k])
    nd_c = col_d[line_k, j_k][by_col]
    sets = [
        TermSet(
            "loss_rows",
            "ref_pos",
            "ref_pos",
            line_k[by_row],
            single(i_k[by_row]),
            single(d_k[by_row]),
            single(i_k[by_row]),
            single(row_d[line_k, i_k][by_row]),
            mean_weights(int(by_row.sum()), n_kept, dev),
            margin,
        ),
        TermSet(
            "loss_cols",
            "ref_pos",
            "ref_pos",
            line_k[by_col],
            single(i_k[by_col]),
            single(d_k[by_col]),
            single(j_k[by_col] + nd_c),
            single(nd_c),
            mean_weights(int(by_col.sum()), n_kept, dev),
            margin,
        ),
    ]
    path_values = sim[line, row, d]
    diagnostics = {
        "occluded_share": torch.tensor(int(occluded.sum()) / max(n_path, 1), dtype=sim.dtype, device=dev),
        "path_similarity": path_values.sum() / max(n_path, 1),
    }
    return HingeTerms(sets, diagnostics)


class ContrastiveDP(Strategy):
    """CONTRASTIVE-DP: matches from the exact maximum-mean path (continuity, ordering), occluded segments
    dropped, each match pushed above the best cell outside its ``t_sup`` neighbourhood in its row and column.

    Args:
        margin: mu >= 0.
        suppression_radius: t_sup >= 0 (dense pixels).
        occlusion_length: t_occ >= 1 (see :func:`occluded_cells`).
        backend: DP backend, see :func:`max_mean_path`.
        edge_radius: deprecated (0.2.0 removes it unless a pool decision keeps it). Also drop the matches on the foreground side of the path's depth jumps, within this many
            pixels (:func:`foreground_edge_rows`; 0, the default, is the paper's rule).
        edge_jump: the smallest disparity step counted as a depth jump (>= 1).
    """

    def __init__(
        self,
        margin: float = 0.2,
        suppression_radius: int = 2,
        occlusion_length: int = 1,
        backend: str = "auto",
        edge_radius: int = 0,
        edge_jump: int = 2,
    ) -> None:
        super().__init__()
        self.margin = check_margin(margin)
        self.suppression_radius = check_int("suppression_radius", suppression_radius, 0)
        # t_occ = 0 would drop every path cell
        self.occlusion_length = check_int("occlusion_length", occlusion_length, 1)
        if backend not in BACKENDS:
            raise StrategyArgumentError(f"unknown backend {backend!r}; valid: {', '.join(BACKENDS)}")
        self.backend = backend
        self.edge_radius = check_int("edge_radius", edge_radius, 0)
        self.edge_jump = check_int("edge_jump", edge_jump, 1)
        if self.edge_radius:
            # never kept by a pool decision (docs/selection.md): trained side by side it changed nothing that shows
            warnings.warn(
                "ContrastiveDP's edge_radius is deprecated and will be removed in ssdm 0.2.0 unless a validation-pool "
                "decision keeps it: it changed nothing measurable (docs/strategies.md)",
                FutureWarning,
                stacklevel=2,
            )

    selects = True

    def select(self, sim_ref_pos, sim_ref_neg=None, sim_neg_pos=None, disparity=None, valid=None) -> HingeTerms:
        return contrastive_dp_terms(
            sim_ref_pos,
            self.margin,
            self.suppression_radius,
            self.occlusion_length,
            self.backend,
            self.edge_radius,
            self.edge_jump,
        )

    def forward(self, sim_ref_pos, sim_ref_neg=None, sim_neg_pos=None, disparity=None, valid=None) -> StrategyOutput:
        check_band(sim_ref_pos)
        path = max_mean_path(sim_ref_pos.detach(), backend=self.backend)
        return contrastive_dp_loss(
            sim_ref_pos,
            path,
            self.margin,
            self.suppression_radius,
            self.occlusion_length,
            self.edge_radius,
            self.edge_jump,
        )
