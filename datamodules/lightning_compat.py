"""Every use of a Lightning internal in ssdm, in one place.

Where Lightning has no public hook for what ssdm needs, the private attribute is read here and nowhere else,
so that a Lightning release that renames one breaks one function, and ``tests/training/test_lightning_compat.py``
(one test per function, on a real ``Trainer``) says which. The module lives in ``datamodules`` because that
package is the lowest one that needs it (``ssdm_lightning`` builds on ``datamodules``, never the reverse).

Uses, and why no public API serves:
- :func:`epoch_batches_done`: a resumed fit must serve the epoch's remaining line batches, not replay its
  first ones; only the fit loop's batch progress knows how many the checkpoint had trained.
- :func:`save_last_checkpoint`, :func:`should_skip_saving_checkpoint`, :func:`last_saved_step`: saving
  ``last.ckpt`` at a step boundary on Ctrl-C / SIGTERM and at the end of training (``ModelCheckpoint``
  saves only on its own schedule).
- :class:`CLIInternals`: from Lightning 2.5.5 on, ``LightningCLI.__init__`` replaces every model argument
  with the checkpoint's when ``--ckpt_path`` is given (ssdm takes only the architecture from it, in its
  public ``parse_arguments``), and ``LightningCLI`` refuses a ``ModelCheckpoint`` callback under
  ``enable_checkpointing false``; both happen in private methods, which this mixin turns off / routes to
  the public-named :meth:`filter_trainer_callbacks` of its subclass.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "epoch_batches_done",
    "save_last_checkpoint",
    "should_skip_saving_checkpoint",
    "last_saved_step",
    "CLIInternals",
]


def epoch_batches_done(trainer: Any) -> tuple[bool, int]:
    """``(restarting, batches)``: whether the fit loop is restoring a checkpoint, and how many batches of
    the current epoch it had trained (``ready`` counts the one whose ``on_train_batch_end`` saved it)."""
    epoch_loop = trainer.fit_loop.epoch_loop
    return bool(epoch_loop.restarting), int(epoch_loop.batch_progress.current.ready)


def save_last_checkpoint(callback: Any, trainer: Any) -> None:
    """Save ``callback``'s ``last.ckpt`` now (its monitored values as Lightning would collect them)."""
    callback._save_last_checkpoint(trainer, callback._monitor_candidates(trainer))


def should_skip_saving_checkpoint(callback: Any, trainer: Any) -> bool:
    """Lightning's own reasons not to save (fast_dev_run, sanity check, a step already saved...)."""
    return bool(callback._should_skip_saving_checkpoint(trainer))


def last_saved_step(callback: Any) -> int:
    """The global step of ``callback``'s newest saved checkpoint (0 before any)."""
    return int(callback._last_global_step_saved)


class CLIInternals:
    """Mixin for a ``LightningCLI`` subclass (placed before ``LightningCLI`` in the bases): the two private
    methods it overrides."""

    def filter_trainer_callbacks(self, config: dict, callbacks: list) -> list:
        return callbacks

    def _parse_ckpt_path(self) -> None:
        # Lightning >= 2.5.5 would overwrite the user's model arguments with the checkpoint's here
        return None

    def _instantiate_trainer(self, config: dict, callbacks: list):
        return super()._instantiate_trainer(config, self.filter_trainer_callbacks(config, callbacks))
