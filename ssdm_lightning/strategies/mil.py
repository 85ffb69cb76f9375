"""MIL (paper eq. mil): the best reference-positive match above the best match with the negative line."""

from __future__ import annotations

import torch

from ._band import check_band, check_same_shape, column_max, row_max
from ._common import check_margin, hinge_mean
from ._maxima import band_maxima
from .base import Strategy, StrategyOutput
from .terms import HingeTerms, TermSet, row_and_column_terms

__all__ = ["MIL", "mil_loss", "mil_terms"]


def mil_loss(
    sim_ref_pos: torch.Tensor, sim_ref_neg: torch.Tensor, sim_neg_pos: torch.Tensor, margin: float = 0.2
) -> StrategyOutput:
    """Rows i >= D: ``max(0, mu - max_j S(r,+)_ij + max_j S(r,-)_ij)``; columns j <= W - 1 - D:
    ``max(0, mu - max_i S(r,+)_ij + max_i S(-,+)_ij)``; each set averaged, rows + cols.

    Args:
        sim_ref_pos, sim_ref_neg, sim_neg_pos: ``(B, W, D+1)``.

    Returns:
        loss, diagnostics ``loss_rows``, ``loss_cols``.
    """
    check_band(sim_ref_pos)
    check_same_shape(sim_ref_pos, sim_ref_neg, "sim_ref_neg")
    check_same_shape(sim_ref_pos, sim_neg_pos, "sim_neg_pos")
    width, n_disp = sim_ref_pos.shape[1:]
    rows = slice(n_disp - 1, None)
    cols = slice(0, width - n_disp + 1)
    r_pos, r_neg = row_max(sim_ref_pos)[:, rows], row_max(sim_ref_neg)[:, rows]
    c_pos, c_neg = column_max(sim_ref_pos)[:, cols], column_max(sim_neg_pos)[:, cols]
    loss_rows = hinge_mean(margin, r_pos, r_neg, torch.isfinite(r_pos) & torch.isfinite(r_neg))
    loss_cols = hinge_mean(margin, c_pos, c_neg, torch.isfinite(c_pos) & torch.isfinite(c_neg))
    return StrategyOutput(loss_rows + loss_cols, {"loss_rows": loss_rows.detach(), "loss_cols": loss_cols.detach()})


@torch.no_grad()
def mil_terms(
    sim_ref_pos: torch.Tensor,
    sim_ref_neg: torch.Tensor,
    sim_neg_pos: torch.Tensor,
    margin: float = 0.2,
    prefix: str = "",
) -> list[TermSet]:
    """The cells :func:`mil_loss` reads: each row's and column's maxima (see :mod:`.terms`)."""
    check_band(sim_ref_pos)
    check_same_shape(sim_ref_pos, sim_ref_neg, "sim_ref_neg")
    check_same_shape(sim_ref_pos, sim_neg_pos, "sim_neg_pos")
    batch, width, n_disp = sim_ref_pos.shape
    first_row, last_col = n_disp - 1, width - n_disp + 1
    rp_v, rp_d, cp_v, cp_d = band_maxima(sim_ref_pos)
    rn_v, rn_d, _, _ = band_maxima(sim_ref_neg)
    _, _, cn_v, cn_d = band_maxima(sim_neg_pos)
    rows = torch.isfinite(rp_v) & torch.isfinite(rn_v)
    rows[:, :first_row] = False
    cols = torch.isfinite(cp_v) & torch.isfinite(cn_v)
    cols[:, last_col:] = False
    line_r, i = torch.nonzero(rows, as_tuple=True)
    line_c, j = torch.nonzero(cols, as_tuple=True)
    return row_and_column_terms(
        prefix,
        ("ref_pos", "ref_neg"),
        (line_r, i, rp_d[line_r, i], rn_d[line_r, i]),
        ("ref_pos", "neg_pos"),
        (line_c, j, cp_d[line_c, j], cn_d[line_c, j]),
        margin,
    )


class MIL(Strategy):
    """MIL (epipolar and disparity-range constraints): needs S(r, -) and S(-, +).

    Args:
        margin: mu >= 0.
    """

    needs_negatives = True
    selects = True

    def __init__(self, margin: float = 0.2) -> None:
        super().__init__()
        self.margin = check_margin(margin)

    def forward(self, sim_ref_pos, sim_ref_neg=None, sim_neg_pos=None, disparity=None, valid=None) -> StrategyOutput:
        return mil_loss(sim_ref_pos, sim_ref_neg, sim_neg_pos, self.margin)

    def select(self, sim_ref_pos, sim_ref_neg=None, sim_neg_pos=None, disparity=None, valid=None) -> HingeTerms:
        return HingeTerms(mil_terms(sim_ref_pos, sim_ref_neg, sim_neg_pos, self.margin))
