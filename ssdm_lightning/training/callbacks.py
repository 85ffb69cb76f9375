"""Training callbacks: pictures of what the learning strategy sees."""

from __future__ import annotations

from typing import Any

import lightning as L
import torch
from lightning.pytorch.loggers import TensorBoardLogger

from ssdm_lightning.strategies import max_mean_path, occluded_cells

__all__ = ["SimilarityMatrixLogger", "similarity_image"]

# colours (RGB in [0, 1]) of the path's kept and occluded cells
KEPT_COLOUR = (1.0, 0.1, 0.1)
OCCLUDED_COLOUR = (0.1, 0.4, 1.0)


def similarity_image(
    band: torch.Tensor, path: torch.Tensor | None = None, kept: torch.Tensor | None = None
) -> torch.Tensor:
    """One line's dense similarity matrix as an RGB image, like the paper's figure.

    Args:
        band: ``(W, D+1)`` banded similarity of one line.
        path: bool ``(W, D+1)``: path cells, drawn red where ``kept`` and blue (occluded) elsewhere.
        kept: bool ``(W, D+1)``; None counts every path cell as kept.

    Returns:
        float ``(3, W, W)`` in [0, 1]: grey similarity (min-max over finite cells), black outside the band.
    """
    width, n_disp = band.shape
    band = band.detach().float().cpu()
    finite = torch.isfinite(band)
    lo = band[finite].min() if finite.any() else torch.tensor(0.0)
    hi = band[finite].max() if finite.any() else torch.tensor(1.0)
    grey = torch.where(finite, (band - lo) / (hi - lo).clamp(min=1e-12), torch.zeros(()))
    rgb = grey[None].repeat(3, 1, 1)  # (3, W, D+1)
    if path is not None:
        path = path.detach().bool().cpu()
        kept = path if kept is None else kept.detach().bool().cpu() & path
        for mask, colour in ((kept, KEPT_COLOUR), (path & ~kept, OCCLUDED_COLOUR)):
            for c in range(3):
                rgb[c][mask] = colour[c]
    # band -> dense (i, j = i - d), without the (W, W) float gather of zoo.similarity for each channel
    image = torch.zeros(3, width, width)
    i = torch.arange(width)[:, None].expand(width, n_disp)
    j = i - torch.arange(n_disp)[None]
    inside = j >= 0
    image[:, i[inside], j[inside]] = rgb[:, inside]
    return image


class SimilarityMatrixLogger(L.Callback):
    """Every ``every_n_steps`` training steps, log one line's similarity matrix with its DP path (red:
    kept, blue: occluded) to TensorBoard, and the share of path cells flagged occluded.

    Reads ``pl_module.last_train_output`` = ``{"sim_ref_pos": (B, W, D+1) detached, "diagnostics":
    StrategyOutput.diagnostics}``; without a ``path`` in the diagnostics (non-DP strategies) it runs
    :func:`max_mean_path` on that line itself and flags occlusions with the strategy's
    ``occlusion_length`` (1 if it has none). Does nothing without a TensorBoard logger.

    Args:
        every_n_steps: logging period in optimizer steps (> 0).
        line: which line of the batch to draw.
        tag: TensorBoard tag prefix.
    """

    def __init__(self, every_n_steps: int = 200, line: int = 0, tag: str = "train/similarity") -> None:
        super().__init__()
        if isinstance(every_n_steps, bool) or not isinstance(every_n_steps, int) or every_n_steps < 1:
            raise ValueError(f"every_n_steps must be an int >= 1, got {every_n_steps!r}")
        if line < 0:
            raise ValueError(f"line must be >= 0, got {line}")
        self.every_n_steps = every_n_steps
        self.line = line
        self.tag = tag

    @staticmethod
    def _tensorboard(trainer: L.Trainer) -> Any:
        for logger in trainer.loggers:
            if isinstance(logger, TensorBoardLogger):
                return logger.experiment
        return None

    def on_train_batch_end(
        self, trainer: L.Trainer, pl_module: L.LightningModule, outputs: Any, batch: Any, batch_idx: int
    ) -> None:
        if trainer.global_step % self.every_n_steps != 0 or not trainer.is_global_zero:
            return
        writer = self._tensorboard(trainer)
        record = getattr(pl_module, "last_train_output", None)
        if writer is None or not isinstance(record, dict) or record.get("sim_ref_pos") is None:
            return
        sim = record["sim_ref_pos"].detach()
        line = min(self.line, sim.shape[0] - 1)
        diagnostics = record.get("diagnostics") or {}
        path = diagnostics.get("path")
        kept = diagnostics.get("kept")
        if path is None:
            path = max_mean_path(sim[line : line + 1])
            # occlusion as CONTRASTIVE-DP would flag it (the module's strategy may carry its t_occ)
            t_occ = getattr(getattr(pl_module, "strategy", None), "occlusion_length", 1)
            kept = (path & ~occluded_cells(path, t_occ))[0]
            path = path[0]
        else:
            path = path[line]
            kept = None if kept is None else kept[line]
        image = similarity_image(sim[line], path, kept)
        step = trainer.global_step
        writer.add_image(self.tag, image, global_step=step, dataformats="CHW")
        n_path = int(path.sum())
        occluded = 0 if kept is None else int((path & ~kept.bool()).sum())
        writer.add_scalar(f"{self.tag}_occluded_share", occluded / max(n_path, 1), global_step=step)
