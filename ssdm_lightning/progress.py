"""Callbacks that tell the user where a run writes and how fast it goes."""

from __future__ import annotations

import time
from pathlib import Path

import lightning as L
from lightning.pytorch.utilities import rank_zero_only

from datamodules import summarize_pairs
from datamodules.lines import batch_lines

from .hardware import bf16_warning


@rank_zero_only
def say(message: str) -> None:
    """Print on the first process only (a user-facing line, not a log record)."""
    print(message, flush=True)


__all__ = ["RunInfo", "LinesPerSecond", "PrecisionCheck"]


class PrecisionCheck(L.Callback):
    """Prints one warning line when a run asks for bf16 on a CPU that emulates it (many times slower than
    float32); see :func:`ssdm_lightning.hardware.bf16_warning`."""

    def setup(self, trainer: L.Trainer, pl_module: L.LightningModule, stage: str) -> None:
        message = bf16_warning(trainer.precision, trainer.strategy.root_device.type)
        if message:
            say(message)


class RunInfo(L.Callback):
    """Prints the run folder (logs) and the checkpoint folder when a run starts and ends."""

    @staticmethod
    def _where(trainer: L.Trainer) -> str:
        log_dir = trainer.log_dir or trainer.default_root_dir
        ckpt = trainer.checkpoint_callback
        ckpt_dir = getattr(ckpt, "dirpath", None) or "(no checkpoints)"
        return f"logs: {Path(log_dir).resolve()}  checkpoints: {Path(ckpt_dir).resolve() if ckpt_dir != '(no checkpoints)' else ckpt_dir}"

    def on_fit_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        say(f"[ssdm] {self._where(trainer)}")
        datamodule = trainer.datamodule
        if hasattr(datamodule, "pairs"):
            # which images trained and which validate: the user asked for some, not others
            for split in ("train", "val"):
                say(f"[ssdm] {split}: {summarize_pairs(datamodule.pairs(split))}")

    def on_fit_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        ckpt = trainer.checkpoint_callback
        last = getattr(ckpt, "last_model_path", "") or getattr(ckpt, "best_model_path", "")
        say(f"[ssdm] finished; {self._where(trainer)}" + (f"  last checkpoint: {last}" if last else ""))

    def on_test_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        say(f"[ssdm] logs: {Path(trainer.log_dir or trainer.default_root_dir).resolve()}")


class LinesPerSecond(L.Callback):
    """Logs the training throughput in epipolar lines per second (shown in the progress bar)."""

    def __init__(self) -> None:
        self._start: float | None = None

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        self._start = time.perf_counter()

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        if self._start is None:
            return
        seconds = time.perf_counter() - self._start
        lines = batch_lines(batch)
        pl_module.log("lines_per_s", lines / max(seconds, 1e-9), prog_bar=True, on_step=True, on_epoch=False,
                      batch_size=lines)
