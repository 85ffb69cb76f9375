"""A strategy's loss as the hinge terms it reads: which band cells, chosen without autograd.

Every loss of this package is a sum of hinges ``weight * max(0, mu - S(p) + S(n))`` whose two sides are
single cells of a band (a row's maximum, a path cell, the best cell outside a neighbourhood), or for the
supervised baseline two cells mixed by linear interpolation. Which cells is decided by maxima and by the
DP, whose gradients are those of the chosen cells (the subgradient of a maximum is its argmax). So a
training step can (1) compute the bands without autograd, (2) let the strategy *select* its cells
(:meth:`Strategy.select`), and (3) recompute just those cells from the descriptors with autograd
(``zoo.StereoMetric.cell_similarity``). The loss and its gradient equal those of the strategy's
``forward`` on bands with autograd, except where two cells tie for a maximum (``forward``'s ``amax`` splits
the gradient between them, a selection gives it to one), and no ``(B, W, D+1)`` tensor ever enters the
graph: the band's backward, several passes over ``B W (D+1)`` floats, is gone.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import torch

from .output import StrategyOutput

__all__ = ["BANDS", "TermSet", "HingeTerms", "CellReader"]

# the bands a term may read: S(r, +), S(r, -), S(-, +)
BANDS = ("ref_pos", "ref_neg", "neg_pos")

# reads cells (line, i, d) of a named band, with autograd: (band, line, i, d) -> (N,)
CellReader = Callable[[str, torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]


@dataclass
class TermSet:
    """``T`` hinge terms ``weight * max(0, margin - P + N)`` between cells of two bands.

    A side is ``sum_k coef[:, k] * S(line, i[:, k], d[:, k])`` over ``K`` cells (``K = 1``, or 2 for an
    interpolated disparity); a cell whose coefficient is 0 is read but does not count.

    Attributes:
        name: the diagnostic it is logged as (``loss_rows``, ``loss_cols``...).
        positive, negative: the bands of the sides (see :data:`BANDS`).
        line: ``(T,)`` int64.
        pos_i, pos_d, neg_i, neg_d: ``(T, K)`` int64 cells, inside the band's finite part.
        pos_coef, neg_coef: ``(T, K)`` float.
        weight: ``(T,)`` float (e.g. one over the number of terms, for a mean).
        margin: mu.
    """

    name: str
    positive: str
    negative: str
    line: torch.Tensor
    pos_i: torch.Tensor
    pos_d: torch.Tensor
    neg_i: torch.Tensor
    neg_d: torch.Tensor
    weight: torch.Tensor
    margin: float
    pos_coef: torch.Tensor | None = None
    neg_coef: torch.Tensor | None = None

    def side(
        self, read: CellReader, band: str, i: torch.Tensor, d: torch.Tensor, coef: torch.Tensor | None
    ) -> torch.Tensor:
        count, cells = i.shape
        if count == 0:
            return torch.zeros(0, device=i.device)
        lines = self.line[:, None].expand(count, cells).reshape(-1)
        values = read(band, lines, i.reshape(-1), d.reshape(-1)).reshape(count, cells)
        if coef is None:
            return values.sum(dim=1)
        return (values * coef.to(values.dtype)).sum(dim=1)

    def loss(self, read: CellReader) -> torch.Tensor:
        """``sum weight * max(0, margin - P + N)`` with autograd through ``read``."""
        positive = self.side(read, self.positive, self.pos_i, self.pos_d, self.pos_coef)
        negative = self.side(read, self.negative, self.neg_i, self.neg_d, self.neg_coef)
        if positive.numel() == 0:
            # no term: a zero that still belongs to the graph of the cells' source, as the dense losses
            return read(self.positive, self.line[:0], self.line[:0], self.line[:0]).sum()
        return (torch.relu(self.margin - positive + negative) * self.weight.to(positive.dtype)).sum()


@dataclass
class HingeTerms:
    """What :meth:`Strategy.select` returns: term sets whose losses add up, and diagnostics that need no
    gradient (0-dim tensors are logged as ``train/<name>``).

    Attributes:
        sets: the term sets.
        diagnostics: named detached tensors.
        groups: diagnostic name -> the names of the sets it sums (``loss_mil`` = MIL's rows + cols...).
    """

    sets: list[TermSet]
    diagnostics: dict[str, torch.Tensor] = field(default_factory=dict)
    groups: dict[str, list[str]] = field(default_factory=dict)

    def bands(self) -> set[str]:
        """The bands the terms read."""
        return {band for s in self.sets for band in (s.positive, s.negative)}

    def loss(self, read: CellReader) -> StrategyOutput:
        """The strategy's loss from the cells ``read`` gives (with autograd), and its diagnostics."""
        parts = {s.name: s.loss(read) for s in self.sets}
        total = sum(parts.values())
        diagnostics = dict(self.diagnostics)
        diagnostics.update({name: value.detach() for name, value in parts.items()})
        for name, members in self.groups.items():
            diagnostics[name] = sum(parts[m] for m in members).detach()
        return StrategyOutput(total, diagnostics)


def single(cells: torch.Tensor) -> torch.Tensor:
    """``(T,)`` -> ``(T, 1)``: one cell per side."""
    return cells[:, None]


def mean_weights(count: int, total: int, device: torch.device) -> torch.Tensor:
    """``count`` weights of ``1 / max(total, 1)``: the terms of a mean over ``total`` entries."""
    # float64, so that a float64 loss divides exactly as the dense losses' mean does
    return torch.full((count,), 1.0 / max(total, 1), dtype=torch.float64, device=device)


def row_and_column_terms(
    prefix: str,
    row_bands: tuple[str, str],
    rows: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor],
    column_bands: tuple[str, str],
    columns: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor],
    margin: float,
) -> list[TermSet]:
    """The two mean hinge sets of MIL and CONTRASTIVE: ``<prefix>loss_rows`` and ``<prefix>loss_cols``.

    ``rows`` is ``(line, i, d_pos, d_neg)`` with ``(K,)`` tensors: in row ``i`` of a line the cell at ``d_pos``
    (of band ``row_bands[0]``) above the cell at ``d_neg`` (of ``row_bands[1]``); ``columns`` is
    ``(line, j, d_pos, d_neg)``: in column ``j`` the cells ``(j + d_pos, d_pos)`` and ``(j + d_neg, d_neg)``.
    """
    line_r, i, pos_r, neg_r = rows
    line_c, j, pos_c, neg_c = columns
    return [
        TermSet(
            f"{prefix}loss_rows",
            *row_bands,
            line_r,
            single(i),
            single(pos_r),
            single(i),
            single(neg_r),
            mean_weights(len(i), len(i), i.device),
            margin,
        ),  # fmt: skip
        TermSet(
            f"{prefix}loss_cols",
            *column_bands,
            line_c,
            single(j + pos_c),
            single(pos_c),
            single(j + neg_c),
            single(neg_c),
            mean_weights(len(j), len(j), j.device),
            margin,
        ),  # fmt: skip
    ]
