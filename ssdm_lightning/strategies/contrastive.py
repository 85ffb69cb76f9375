"""CONTRASTIVE (paper eq. contrastive): best match vs second best outside the maximum's neighbourhood."""

from __future__ import annotations

import torch

from ._band import check_band, column_band
from ._common import check_int, check_margin, hinge_mean
from ._maxima import band_maxima
from .base import Strategy, StrategyOutput
from .terms import HingeTerms, TermSet, row_and_column_terms

__all__ = ["Contrastive", "contrastive_loss", "contrastive_terms", "best_and_second"]


def best_and_second(lines: torch.Tensor, radius: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Maximum and second maximum along the last dim, the second ignoring every cell within ``radius``
    of the maximum: ``(..., K)`` -> two ``(...)`` (the second is ``-inf`` when nothing is left)."""
    best, arg = lines.max(dim=-1)
    k = torch.arange(lines.shape[-1], device=lines.device)
    near = (k - arg[..., None]).abs() <= radius
    return best, lines.masked_fill(near, float("-inf")).amax(dim=-1)


def contrastive_loss(sim: torch.Tensor, margin: float = 0.2, suppression_radius: int = 2) -> StrategyOutput:
    """Rows i >= D (every disparity inside the image) and columns j <= W - 1 - D (every disparity inside):
    ``max(0, mu - best + second)``, averaged over each set's lines that have a second best, rows + cols.

    Within a dense row, a j distance equals a d distance, and within a column band row too, so the
    suppression radius applies along d in both.

    Args:
        sim: S(r, +) ``(B, W, D+1)``.

    Returns:
        loss, diagnostics ``loss_rows``, ``loss_cols``.
    """
    check_band(sim)
    width, n_disp = sim.shape[1:]
    rows = sim[:, n_disp - 1 :]
    cols = column_band(sim)[:, : width - n_disp + 1]
    r_best, r_second = best_and_second(rows, suppression_radius)
    c_best, c_second = best_and_second(cols, suppression_radius)
    loss_rows = hinge_mean(margin, r_best, r_second, torch.isfinite(r_best) & torch.isfinite(r_second))
    loss_cols = hinge_mean(margin, c_best, c_second, torch.isfinite(c_best) & torch.isfinite(c_second))
    return StrategyOutput(loss_rows + loss_cols, {"loss_rows": loss_rows.detach(), "loss_cols": loss_cols.detach()})


@torch.no_grad()
def contrastive_terms(
    sim: torch.Tensor, margin: float = 0.2, suppression_radius: int = 2, prefix: str = ""
) -> list[TermSet]:
    """The cells :func:`contrastive_loss` reads: each row's and column's best and second best."""
    check_band(sim)
    batch, width, n_disp = sim.shape
    r = suppression_radius
    best_rv, best_rd, best_cv, best_cd = band_maxima(sim)
    second_rv, second_rd, second_cv, second_cd = band_maxima(sim, best_rd - r, best_rd + r, best_cd - r, best_cd + r)
    rows = torch.isfinite(best_rv) & torch.isfinite(second_rv)
    rows[:, : n_disp - 1] = False
    cols = torch.isfinite(best_cv) & torch.isfinite(second_cv)
    cols[:, width - n_disp + 1 :] = False
    line_r, i = torch.nonzero(rows, as_tuple=True)
    line_c, j = torch.nonzero(cols, as_tuple=True)
    return row_and_column_terms(
        prefix,
        ("ref_pos", "ref_pos"),
        (line_r, i, best_rd[line_r, i], second_rd[line_r, i]),
        ("ref_pos", "ref_pos"),
        (line_c, j, best_cd[line_c, j], second_cd[line_c, j]),
        margin,
    )


class Contrastive(Strategy):
    """CONTRASTIVE: uniqueness: each line's best match above its second best (outside +-t_sup).

    Unlike the original code, the suppression radius (not the occlusion length) sets the neighbourhood.

    Args:
        margin: mu >= 0.
        suppression_radius: t_sup >= 0.
    """

    selects = True

    def __init__(self, margin: float = 0.2, suppression_radius: int = 2) -> None:
        super().__init__()
        self.margin = check_margin(margin)
        self.suppression_radius = check_int("suppression_radius", suppression_radius, 0)

    def forward(self, sim_ref_pos, sim_ref_neg=None, sim_neg_pos=None, disparity=None, valid=None) -> StrategyOutput:
        return contrastive_loss(sim_ref_pos, self.margin, self.suppression_radius)

    def select(self, sim_ref_pos, sim_ref_neg=None, sim_neg_pos=None, disparity=None, valid=None) -> HingeTerms:
        return HingeTerms(contrastive_terms(sim_ref_pos, self.margin, self.suppression_radius))
