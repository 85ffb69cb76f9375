"""The learning rate over a training budget: constant, then lowered once for the last part of the budget.

Runs here are budgeted in wall time (``--trainer.max_time``) as often as in steps, so the schedule is a
function of the share of the budget spent, the larger of elapsed / ``max_time`` and ``global_step`` /
``max_steps``, not of a step count fixed in advance. It is recomputed at every step from that share, so a
resumed run (Lightning's ``Timer`` restores its elapsed time from the checkpoint) takes up the same rate.
"""

from __future__ import annotations

import math

import lightning as L
from lightning.pytorch.callbacks import Timer

__all__ = ["budget_fraction", "time_remaining", "scheduled_lr", "check_lr_drop"]


def time_remaining(trainer: L.Trainer) -> tuple[float, float] | None:
    """``(elapsed, remaining)`` training seconds of a ``--trainer.max_time`` budget; None without one."""
    timer = next((c for c in getattr(trainer, "callbacks", ()) if isinstance(c, Timer)), None)
    remaining = None if timer is None else timer.time_remaining("train")
    return None if remaining is None else (timer.time_elapsed("train"), remaining)


def budget_fraction(trainer: L.Trainer) -> float | None:
    """The share of the training budget spent, in [0, 1]: the larger of the time share (``max_time``) and
    the step share (``max_steps``); None where the run has neither (an epoch budget is not read)."""
    shares = []
    timed = time_remaining(trainer)
    if timed is not None:
        elapsed, remaining = timed
        if elapsed + remaining > 0:
            shares.append(elapsed / (elapsed + remaining))
    if trainer.max_steps is not None and trainer.max_steps > 0:
        shares.append(trainer.global_step / trainer.max_steps)
    return min(1.0, max(shares)) if shares else None


def scheduled_lr(lr: float, fraction: float | None, drop_at: float | None, factor: float) -> float:
    """``lr`` until ``drop_at`` of the budget is spent, ``lr * factor`` after (``drop_at`` None: always ``lr``)."""
    if drop_at is None or fraction is None or fraction < drop_at:
        return lr
    return lr * factor


def check_lr_drop(drop_at: float | None, factor: float) -> None:
    """``ValueError`` naming the setting where ``drop_at`` is outside (0, 1) or ``factor`` outside (0, 1]."""
    if drop_at is not None and (
        isinstance(drop_at, bool) or not isinstance(drop_at, (int, float)) or not 0 < drop_at < 1
    ):
        raise ValueError(f"model.lr_drop_at must be a share of the budget in (0, 1), got {drop_at!r}")
    if (
        isinstance(factor, bool)
        or not isinstance(factor, (int, float))
        or not math.isfinite(factor)
        or not 0 < factor <= 1
    ):
        raise ValueError(f"model.lr_drop_factor must be in (0, 1], got {factor!r}")
