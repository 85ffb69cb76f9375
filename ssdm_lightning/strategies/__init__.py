"""Learning strategies: each a loss object over banded similarity matrices, selected by name."""

from __future__ import annotations

import inspect
from typing import Any

from .base import Strategy, StrategyOutput
from .contrastive import Contrastive, contrastive_loss, contrastive_terms
from .contrastive_dp import ContrastiveDP, contrastive_dp_loss, contrastive_dp_terms, occluded_cells
from .dp import MaxMeanPath, max_mean_path, numba_available, path_rows, solve_max_mean_path
from .mil import MIL, mil_loss, mil_terms
from .mil_contrastive import MILContrastive
from .supervised import Supervised, supervised_loss, supervised_terms
from .terms import BANDS, HingeTerms, TermSet

__all__ = [
    "Strategy",
    "StrategyOutput",
    "STRATEGIES",
    "get_strategy",
    "list_strategies",
    "Contrastive",
    "contrastive_loss",
    "MIL",
    "mil_loss",
    "MILContrastive",
    "Supervised",
    "supervised_loss",
    "ContrastiveDP",
    "contrastive_dp_loss",
    "occluded_cells",
    "MaxMeanPath",
    "max_mean_path",
    "solve_max_mean_path",
    "numba_available",
    "path_rows",
    "HingeTerms",
    "TermSet",
    "BANDS",
    "mil_terms",
    "contrastive_terms",
    "contrastive_dp_terms",
    "supervised_terms",
]

STRATEGIES: dict[str, type[Strategy]] = {
    "mil": MIL,
    "contrastive": Contrastive,
    "mil_contrastive": MILContrastive,
    "contrastive_dp": ContrastiveDP,
    "supervised": Supervised,
}


def list_strategies() -> list[str]:
    """Names accepted by :func:`get_strategy`."""
    return sorted(STRATEGIES)


def get_strategy(name: str, **kwargs: Any) -> Strategy:
    """Build a strategy by name. Keyword arguments its constructor does not take are ignored, so one set
    of hyper-parameters (margin, suppression_radius, occlusion_length, ...) serves every strategy."""
    if name not in STRATEGIES:
        raise ValueError(f"unknown strategy {name!r}; valid: {', '.join(list_strategies())}")
    cls = STRATEGIES[name]
    accepted = inspect.signature(cls.__init__).parameters
    return cls(**{k: v for k, v in kwargs.items() if k in accepted})
