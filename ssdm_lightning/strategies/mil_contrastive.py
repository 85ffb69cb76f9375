"""MIL-CONTRASTIVE: the sum of the MIL and CONTRASTIVE losses, each term once."""

from __future__ import annotations

from .base import StrategyOutput
from .contrastive import Contrastive, contrastive_loss, contrastive_terms
from .mil import mil_loss, mil_terms
from .terms import HingeTerms

__all__ = ["MILContrastive"]


class MILContrastive(Contrastive):
    """MIL + CONTRASTIVE (the original code added its forward contrastive term twice; here each term
    enters exactly once). Diagnostics: ``mil_loss_rows``, ``mil_loss_cols``, ``contrastive_loss_rows``, ...

    Args:
        margin: mu >= 0 (both parts).
        suppression_radius: t_sup >= 0 (contrastive part).
    """

    needs_negatives = True  # CONTRASTIVE's settings (its __init__), MIL's negatives

    def forward(self, sim_ref_pos, sim_ref_neg=None, sim_neg_pos=None, disparity=None, valid=None) -> StrategyOutput:
        mil = mil_loss(sim_ref_pos, sim_ref_neg, sim_neg_pos, self.margin)
        con = contrastive_loss(sim_ref_pos, self.margin, self.suppression_radius)
        diagnostics = {f"mil_{k}": v for k, v in mil.diagnostics.items()}
        diagnostics.update({f"contrastive_{k}": v for k, v in con.diagnostics.items()})
        diagnostics["loss_mil"] = mil.loss.detach()
        diagnostics["loss_contrastive"] = con.loss.detach()
        return StrategyOutput(mil.loss + con.loss, diagnostics)

    def select(self, sim_ref_pos, sim_ref_neg=None, sim_neg_pos=None, disparity=None, valid=None) -> HingeTerms:
        sets = mil_terms(sim_ref_pos, sim_ref_neg, sim_neg_pos, self.margin, prefix="mil_")
        sets += contrastive_terms(sim_ref_pos, self.margin, self.suppression_radius, prefix="contrastive_")
        groups = {
            "loss_mil": ["mil_loss_rows", "mil_loss_cols"],
            "loss_contrastive": ["contrastive_loss_rows", "contrastive_loss_cols"],
        }
        return HingeTerms(sets, groups=groups)
