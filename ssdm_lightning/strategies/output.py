"""What every learning strategy returns (its own module, so that the loss terms and the base class both
import it without importing each other)."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

__all__ = ["StrategyOutput"]


@dataclass
class StrategyOutput:
    """A strategy's scalar loss and its diagnostics.

    Attributes:
        loss: scalar tensor to minimise.
        diagnostics: named tensors; 0-dim ones are logged as ``train/<name>``; others (masks, paths of shape
            ``(B, W, D+1)``) are for callbacks and plots.
    """

    loss: torch.Tensor
    diagnostics: dict[str, torch.Tensor] = field(default_factory=dict)
