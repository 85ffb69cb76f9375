"""Argument checks and reductions shared by the strategies."""

from __future__ import annotations

import torch


class StrategyArgumentError(ValueError):
    """A strategy argument out of range (the ``ssdm`` command reports it in one line, exit status 1)."""


def check_margin(margin: float) -> float:
    """Raise ``ValueError`` unless ``margin`` is a finite number >= 0; return it as float."""
    if isinstance(margin, bool) or not isinstance(margin, (int, float)):
        raise TypeError(f"margin must be a number, got {type(margin).__name__}")
    if not margin >= 0 or margin == float("inf"):
        raise StrategyArgumentError(f"margin must be finite and >= 0, got {margin}")
    return float(margin)


def check_int(name: str, value: int, minimum: int) -> int:
    """Raise unless ``value`` is an int >= ``minimum``; return it."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(f"{name} must be an int, got {type(value).__name__}")
    if value < minimum:
        raise StrategyArgumentError(f"{name} must be >= {minimum}, got {value}")
    return value


def hinge_mean(margin: float, positive: torch.Tensor, negative: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """``mean over valid of max(0, margin - positive + negative)``; 0 (still in the graph) if none is valid.

    Only valid entries enter the arithmetic, so ``-inf`` elsewhere yields neither inf nor NaN gradients.
    """
    terms = torch.relu(margin - positive[valid] + negative[valid])
    return terms.sum() / valid.sum().clamp(min=1)


def hinge_sum(margin: float, positive: torch.Tensor, negative: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """``sum over valid of max(0, margin - positive + negative)``."""
    return torch.relu(margin - positive[valid] + negative[valid]).sum()
