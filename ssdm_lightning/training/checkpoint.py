"""Checkpoints that survive any kill: atomic writes beside the target, safe loading, a save on Ctrl-C / SIGTERM.

Lightning's own atomic save writes into the system's temp folder and moves the file into place; across
filesystems (a run folder on ``/dev/shm`` or a network disk) the move is a copy that a kill can cut short, and
the temp file is left behind. Here the temp file lies beside the target, is flushed and fsynced, and
``os.replace`` renames it (atomic within one folder), so ``last.ckpt`` is always the old file or the new one.

Every checkpoint a user passes is read with ``torch.load(weights_only=True)``: a file holding code (a pickle
``__reduce__``) is refused, not run. The saves at a step boundary reach ``ModelCheckpoint``'s internals
through :mod:`datamodules.lightning_compat`, the one module that holds ssdm's uses of Lightning internals.
"""

from __future__ import annotations

import os
import signal
from collections.abc import Callable
from pathlib import Path
from typing import Any

import lightning as L
import torch
from lightning.fabric.plugins.io.torch_io import TorchCheckpointIO
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.utilities.exceptions import SIGTERMException

from datamodules.formats import TEMP_SUFFIX, atomic_write
from datamodules.lightning_compat import last_saved_step, save_last_checkpoint, should_skip_saving_checkpoint
from ssdm_lightning.inference.weights import (  # the reading half, light enough for inference
    CheckpointError,
    check_saved_classes,
    known_class_paths,
    load_checkpoint,
)
from ssdm_lightning.training import interrupts

__all__ = [
    "SSDMCheckpoint",
    "AtomicCheckpointIO",
    "CheckpointError",
    "CheckpointSaveError",
    "atomic_save",
    "load_checkpoint",
    "check_saved_classes",
    "known_class_paths",
    "TEMP_SUFFIX",
]


class CheckpointSaveError(OSError):
    """A checkpoint that could not be written (a full or read-only disk); the one before it is kept whole."""


def atomic_save(obj: Any, path: str | os.PathLike) -> Path:
    """``torch.save(obj)`` to ``path`` atomically and fsynced (:func:`datamodules.formats.atomic_write`).

    Raises:
        CheckpointSaveError: the write failed (torch's zip writer says only "file write failed"); ``path``
            is as it was.
    """
    try:
        return atomic_write(path, lambda f: torch.save(obj, f))
    except (OSError, RuntimeError) as error:
        # torch's zip writer turns the OSError of a full disk into a RuntimeError ("file write failed",
        # "unexpected pos ...") raised while handling it
        cause = error if isinstance(error, OSError) else error.__context__
        if not isinstance(cause, OSError) and "write" not in str(error).lower():
            raise
        reason = (
            (cause.strerror or str(cause.args[0] if cause.args else cause))
            if isinstance(cause, OSError)
            else "file write failed"
        )
        kept = " (the one there is kept whole)" if Path(path).exists() else ""
        raise CheckpointSaveError(
            f"could not save checkpoint {str(path)!r}{kept}: {reason}: a full or read-only disk? free space and "
            "resume with --ckpt_path last"
        ) from None


class AtomicCheckpointIO(TorchCheckpointIO):
    """Lightning's checkpoint I/O with :func:`atomic_save` and :func:`load_checkpoint` (``weights_only``)."""

    def save_checkpoint(self, checkpoint: dict[str, Any], path: Any, storage_options: Any | None = None) -> None:
        if storage_options is not None:
            return super().save_checkpoint(checkpoint, path, storage_options)
        atomic_save(checkpoint, path)

    def load_checkpoint(
        self,
        path: Any,
        map_location: Callable | None = lambda storage, loc: storage,
        weights_only: bool | None = None,
    ) -> dict[str, Any]:
        return load_checkpoint(path, map_location)


class SSDMCheckpoint(ModelCheckpoint):
    """``ModelCheckpoint`` whose ``last.ckpt`` always holds the final step of a fit, written atomically.

    Lightning's own saves every ``every_n_train_steps`` (or epochs), and at the end of training only when
    nothing was saved at all, so the steps after the last multiple were lost. Here ``last.ckpt`` is also
    written at the end of training, and when Ctrl-C or SIGTERM asks the run to stop: the signal is noted, the
    step in progress finishes, ``last.ckpt`` is saved, and :class:`~ssdm_lightning.training.interrupts.StopRequested`
    ends the run (the ``ssdm`` command exits 130 / 143). A run that fails (a non-finite loss) saves nothing:
    the last good checkpoint stays.
    """

    def setup(self, trainer: L.Trainer, pl_module: L.LightningModule, stage: str) -> None:
        super().setup(trainer, pl_module, stage)
        if type(trainer.strategy.checkpoint_io) is TorchCheckpointIO:
            trainer.strategy.checkpoint_io = AtomicCheckpointIO()

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        interrupts.defer(True)

    def on_train_batch_end(
        self, trainer: L.Trainer, pl_module: L.LightningModule, outputs, batch, batch_idx: int
    ) -> None:
        super().on_train_batch_end(trainer, pl_module, outputs, batch, batch_idx)
        self._stop_if_asked(trainer)

    def on_validation_batch_end(
        self, trainer: L.Trainer, pl_module: L.LightningModule, outputs, batch, batch_idx: int, dataloader_idx: int = 0
    ) -> None:
        if trainer.training or trainer.state.fn == "fit":
            self._stop_if_asked(trainer)

    def _save_now(self, trainer: L.Trainer) -> str | None:
        """Save ``last.ckpt`` at the current step (nothing before the first step); its path, or None."""
        if not self.save_last or trainer.global_step == 0 or trainer.sanity_checking:
            return None
        if last_saved_step(self) != trainer.global_step:
            save_last_checkpoint(self, trainer)
        return self.last_model_path or None

    def _stop_if_asked(self, trainer: L.Trainer) -> None:
        signum = interrupts.received()
        if signum is None:
            return
        saved = self._save_now(trainer)
        raise interrupts.StopRequested(signum, trainer.global_step, saved)

    def on_exception(self, trainer: L.Trainer, pl_module: L.LightningModule, exception: BaseException) -> None:
        # Lightning's own SIGTERM stop (between steps, where the weights are consistent) saves too. It wins
        # over _stop_if_asked when the signal lands after on_train_batch_end (in the logger flush or the
        # validation check), so the command is told the step and the path here
        if isinstance(exception, SIGTERMException):
            saved = self._save_now(trainer)
            interrupts.record_stop(interrupts.StopRequested(signal.SIGTERM, trainer.global_step, saved))

    def on_train_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self.save_last and not should_skip_saving_checkpoint(self, trainer):
            save_last_checkpoint(self, trainer)
        else:
            super().on_train_end(trainer, pl_module)

    def teardown(self, trainer: L.Trainer, pl_module: L.LightningModule, stage: str) -> None:
        interrupts.defer(False)
        super().teardown(trainer, pl_module, stage)
