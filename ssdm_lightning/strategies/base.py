"""What every learning strategy (a loss object) takes and returns."""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import nn

from .output import StrategyOutput

if TYPE_CHECKING:  # pragma: no cover
    from .terms import HingeTerms

__all__ = ["Strategy", "StrategyOutput"]


class Strategy(nn.Module):
    """Base class of the learning strategies.

    Inputs are banded similarities ``(B, W, D+1)`` (see ``zoo.similarity``), ``-inf`` at invalid cells:
    ``sim_ref_pos`` = S(r, +), ``sim_ref_neg`` = S(r, -), ``sim_neg_pos`` = S(-, +).

    Class attributes tell the caller what to compute:
        needs_negatives: whether S(r, -) and S(-, +) are used (MIL family).
        needs_ground_truth: whether ``disparity`` ``(B, W)`` and ``valid`` ``(B, W)`` are used (supervised).
    """

    needs_negatives: bool = False
    needs_ground_truth: bool = False
    #: whether :meth:`select` is implemented (the training step then reads only the selected cells)
    selects: bool = False

    def forward(
        self,
        sim_ref_pos: torch.Tensor,
        sim_ref_neg: torch.Tensor | None = None,
        sim_neg_pos: torch.Tensor | None = None,
        disparity: torch.Tensor | None = None,
        valid: torch.Tensor | None = None,
    ) -> StrategyOutput:
        raise NotImplementedError

    def select(
        self,
        sim_ref_pos: torch.Tensor,
        sim_ref_neg: torch.Tensor | None = None,
        sim_neg_pos: torch.Tensor | None = None,
        disparity: torch.Tensor | None = None,
        valid: torch.Tensor | None = None,
    ) -> HingeTerms:
        """The cells the loss of :meth:`forward` reads, chosen on bands without autograd (see
        :mod:`ssdm_lightning.strategies.terms`); strategies that implement it set ``selects = True``."""
        raise NotImplementedError(f"{type(self).__name__} has no select(); the training step uses forward()")
