"""Checkpointing that never loses the end of a run."""

from __future__ import annotations

import lightning as L
from lightning.pytorch.callbacks import ModelCheckpoint

__all__ = ["SSDMCheckpoint"]


class SSDMCheckpoint(ModelCheckpoint):
    """``ModelCheckpoint`` whose ``last.ckpt`` always holds the final step of a fit.

    Lightning's own saves every ``every_n_train_steps`` (or epochs), and at the end of training only when
    nothing was saved at all, so the steps after the last multiple were lost. Writes are Lightning's atomic
    ones (a temporary file moved into place), so a kill never leaves a half-written checkpoint.
    """

    def on_train_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self.save_last and not self._should_skip_saving_checkpoint(trainer):
            self._save_last_checkpoint(trainer, self._monitor_candidates(trainer))
        else:
            super().on_train_end(trainer, pl_module)
