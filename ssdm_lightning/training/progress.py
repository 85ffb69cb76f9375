"""Callbacks that tell the user where a run writes and how fast it goes."""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path
from typing import IO

import lightning as L
from lightning.pytorch.utilities import rank_zero_only

from datamodules import summarize_pairs
from datamodules.lines import batch_lines
from ssdm_lightning.system.hardware import bf16_warning
from ssdm_lightning.training.schedule import time_remaining


@rank_zero_only
def say(message: str) -> None:
    """Print on the first process only (a user-facing line, not a log record)."""
    print(message, flush=True)


__all__ = [
    "RunInfo",
    "LinesPerSecond",
    "PairsPerSecond",
    "PrecisionCheck",
    "LineProgress",
    "is_terminal",
    "format_duration",
]


def is_terminal(*streams: IO | None) -> bool:
    """Whether every stream (default: stdout and stderr) is a terminal; a pipe, file or CI log is not."""
    streams = streams or (sys.stdout, sys.stderr)
    return all(stream is not None and hasattr(stream, "isatty") and stream.isatty() for stream in streams)


def format_duration(seconds: float) -> str:
    """``3725.2`` -> ``"1:02:05"``; ``"?"`` when unknown."""
    if not math.isfinite(seconds) or seconds < 0:
        return "?"
    seconds = int(round(seconds))
    return f"{seconds // 3600}:{seconds % 3600 // 60:02d}:{seconds % 60:02d}"


class PrecisionCheck(L.Callback):
    """Prints one warning line when a run asks for bf16 on a CPU that emulates it (many times slower than
    float32); see :func:`ssdm_lightning.system.hardware.bf16_warning`."""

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
        pl_module.log(
            "lines_per_s", lines / max(seconds, 1e-9), prog_bar=True, on_step=True, on_epoch=False, batch_size=lines
        )


class PairsPerSecond(L.Callback):
    """At the end of ``ssdm predict``, its closing line: how many pairs, in how long, pairs per second (wall time
    from the start of the loop to its end: loading, computing and writing) and, given ``output_dir``, where
    they were written."""

    def __init__(self, output_dir: str | None = None) -> None:
        self._start: float | None = None
        self.pairs = 0
        self.output_dir = output_dir

    def on_predict_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._start, self.pairs = time.perf_counter(), 0

    def on_predict_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0) -> None:
        disparity = outputs.get("disparity") if isinstance(outputs, dict) else None
        self.pairs += int(disparity.shape[0]) if disparity is not None and disparity.dim() == 3 else 1

    def on_predict_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self._start is None or not self.pairs:
            return
        seconds = time.perf_counter() - self._start
        where = f"; wrote them to {self.output_dir}" if self.output_dir else ""
        rate = self.pairs / max(seconds, 1e-9)
        say(f"[ssdm] predicted {self.pairs} pair(s) in {seconds:.1f} s: {rate:.2f} pairs/s{where}")


class LineProgress(L.Callback):
    """Training progress as one line every ``every_n_steps`` steps, for logs read by machines (a pipe, a file,
    CI): ``[ssdm] step 100/150  loss 0.1234  lines/s 512  ETA 0:00:41``. It prints only when the run has no
    progress bar, which ``ssdm`` turns off by default when stdout or stderr is not a terminal (carriage-return
    bars make walls of several MB there); ``--trainer.enable_progress_bar true`` brings the bar back.

    Args:
        every_n_steps: steps between lines (the last step always gets one).
        stream: where lines go (default: stdout at print time).
    """

    def __init__(self, every_n_steps: int = 50, stream: IO | None = None) -> None:
        if every_n_steps < 1:
            raise ValueError(f"every_n_steps must be >= 1, got {every_n_steps}")
        self.every_n_steps = every_n_steps
        self.stream = stream
        self._start: float | None = None
        self._start_step = 0
        self._mark: tuple[float, int] = (0.0, 0)

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._start = time.perf_counter()
        self._start_step = trainer.global_step
        self._mark = (self._start, 0)

    def line(self, step: int, total: float, loss: float | None, lines_per_s: float, eta: float) -> str:
        """The text of one progress line."""
        of = f"/{int(total)}" if math.isfinite(total) else ""
        loss_text = f"{loss:.4f}" if loss is not None and math.isfinite(loss) else "?"
        return f"[ssdm] step {step}{of}  loss {loss_text}  lines/s {lines_per_s:.0f}  ETA {format_duration(eta)}"

    @rank_zero_only
    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        if trainer.progress_bar_callback is not None or self._start is None:
            return
        now = time.perf_counter()
        mark_time, mark_lines = self._mark
        lines = mark_lines + batch_lines(batch)
        step = trainer.global_step
        total = float(trainer.max_steps) if trainer.max_steps and trainer.max_steps > 0 else float("inf")
        if step % self.every_n_steps and step < total:
            self._mark = (mark_time, lines)
            return
        loss = trainer.callback_metrics.get("train/loss")
        done = step - self._start_step
        eta = (total - step) * (now - self._start) / done if done > 0 else float("nan")
        timed = time_remaining(trainer)
        if timed is not None and not eta <= timed[1]:  # --trainer.max_time ends it first (also: eta NaN)
            eta = max(timed[1], 0.0)
        text = self.line(step, total, None if loss is None else float(loss), lines / max(now - mark_time, 1e-9), eta)
        print(text, file=self.stream or sys.stdout, flush=True)
        self._mark = (now, 0)
