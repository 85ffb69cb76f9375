"""The LightningModule: one zoo metric trained by one learning strategy, evaluated by WTA error."""

from __future__ import annotations

import logging
import math

import lightning as L
import torch
from torchmetrics import MeanMetric

import zoo

from .strategies import get_strategy, list_strategies

__all__ = ["SSDMModule", "CheckpointMismatchError", "wta_disparity", "bad_pixel_counts"]

log = logging.getLogger(__name__)


class CheckpointMismatchError(ValueError):
    """A checkpoint whose architecture differs from the configured one."""


def wta_disparity(cost_volume: torch.Tensor) -> torch.Tensor:
    """Winner-take-all disparity of a similarity volume ``(B, D+1, H, W)`` -> ``(B, H, W)`` float.

    ``-inf`` cells (x < d) never win while any finite cell is left in the column.
    """
    return cost_volume.argmax(dim=1).to(torch.float32)


def bad_pixel_counts(
    pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor, threshold: float = 3.0
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixels of ``mask`` whose disparity is off by more than ``threshold``, and the pixels of ``mask``.

    Args:
        pred, gt: ``(B, H, W)`` disparities. mask: ``(B, H, W)`` bool.
    """
    if pred.shape != gt.shape or gt.shape != mask.shape:
        raise ValueError(
            f"prediction, GT and mask sizes differ: {tuple(pred.shape)}, {tuple(gt.shape)}, {tuple(mask.shape)}"
        )
    bad = ((pred - gt).abs() > threshold) & mask
    return bad.sum(), mask.sum()


class SSDMModule(L.LightningModule):
    """A deep patch-similarity metric learned by a (semi-)supervised strategy.

    Args:
        net: zoo model name (``zoo.list_models()``).
        preset: ``"kitti"`` or ``"middlebury"`` (MC-CNN's layer counts and patch sizes).
        strategy: learning strategy (a loss, not Lightning's ``--trainer.strategy``):
            ``ssdm_lightning.strategies.list_strategies()``.
        margin: hinge margin mu (0.2).
        suppression_radius: t_sup, cells around a maximum or a path left out of the second best (2).
        occlusion_length: t_occ, horizontal/vertical path runs longer than this are occlusions (1).
        positive_offset, negative_low, negative_high: the supervised baseline's sampling offsets
            (MC-CNN KITTI 1 / 4 / 10).
        lr: Adam learning rate (1e-4 in the paper).
        wta_threshold: a pixel is wrong when off by more than this (3 px).
    """

    def __init__(
        self,
        net: str = "mccnn_fst",
        preset: str = "kitti",
        strategy: str = "contrastive_dp",
        margin: float = 0.2,
        suppression_radius: int = 2,
        occlusion_length: int = 1,
        positive_offset: float = 1.0,
        negative_low: float = 4.0,
        negative_high: float = 10.0,
        lr: float = 1e-4,
        wta_threshold: float = 3.0,
    ) -> None:
        super().__init__()
        self.save_hyperparameters()
        if strategy not in list_strategies():
            raise ValueError(f"unknown strategy {strategy!r}; valid: {', '.join(list_strategies())}")
        self.metric = zoo.get_model(net, preset=preset)
        self.strategy = get_strategy(
            strategy,
            margin=margin,
            suppression_radius=suppression_radius,
            occlusion_length=occlusion_length,
            positive_offset=positive_offset,
            negative_low=negative_low,
            negative_high=negative_high,
        )
        self.wta_threshold = wta_threshold
        self.val_wta = MeanMetric()
        self.test_wta = MeanMetric()
        self.last_train_output: dict = {}

    # -- set-up checks --------------------------------------------------------------------------------
    def setup(self, stage: str) -> None:
        if stage == "fit" and not self.metric.trainable:
            raise ValueError(
                f"model {self.hparams.net!r} has no parameters to train; evaluate it with `ssdm test` instead"
            )
        datamodule = getattr(self.trainer, "datamodule", None) if self._trainer is not None else None
        strip = getattr(datamodule, "strip_height", None)
        if stage == "fit" and strip is not None and strip < self.metric.receptive_field:
            raise ValueError(
                f"data.strip_height {strip} is shorter than the receptive field {self.metric.receptive_field} of "
                f"{self.hparams.net} (preset {self.hparams.preset})"
            )

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        # a checkpoint of another architecture fails here, in one sentence, before any weight is loaded
        saved = checkpoint.get("hyper_parameters", {})
        for key in ("net", "preset"):
            if key in saved and saved[key] != self.hparams[key]:
                raise CheckpointMismatchError(
                    f"checkpoint was trained with {key}={saved[key]!r}, but this run has {key}={self.hparams[key]!r}; "
                    f"pass --model.{key} {saved[key]}"
                )

    def configure_optimizers(self) -> torch.optim.Optimizer:
        return torch.optim.Adam(self.metric.parameters(), lr=self.hparams.lr)

    # -- training -------------------------------------------------------------------------------------
    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        max_disparity = int(batch["max_disparity"])
        metric = self.metric
        ref = metric.embed_lines(batch["reference"], "left")
        pos = metric.embed_lines(batch["positive"], "right")
        sim_ref_pos = metric.similarity(ref, pos, max_disparity)
        sim_ref_neg = sim_neg_pos = None
        if self.strategy.needs_negatives:
            neg = metric.embed_lines(batch["negative"], "right")
            sim_ref_neg = metric.similarity(ref, neg, max_disparity)
            sim_neg_pos = metric.similarity(neg, pos, max_disparity)
        disparity = valid = None
        if self.strategy.needs_ground_truth:
            if "disparity" not in batch:
                raise ValueError(
                    f"strategy {self.hparams.strategy!r} needs ground truth, but the training pairs have none"
                )
            disparity, valid = batch["disparity"], batch["valid"]
        out = self.strategy(sim_ref_pos, sim_ref_neg, sim_neg_pos, disparity=disparity, valid=valid)
        loss = out.loss
        if not torch.isfinite(loss):
            # stop before the optimizer step corrupts the weights
            raise FloatingPointError(
                f"non-finite loss {loss.item()} at global step {self.global_step} (batch {batch_idx}, "
                f"pair index {int(batch.get('pair_index', -1))}, rows {batch['rows'][:8].tolist()}...)"
            )
        lines = batch["reference"].shape[0]
        self.log("train/loss", loss, prog_bar=True, batch_size=lines)
        for name, value in out.diagnostics.items():
            if isinstance(value, torch.Tensor) and value.dim() == 0:
                self.log(f"train/{name}", value.float(), batch_size=lines)
        self.last_train_output = {"sim_ref_pos": sim_ref_pos.detach(), "diagnostics": out.diagnostics}
        return loss

    # -- evaluation -----------------------------------------------------------------------------------
    def forward(self, left: torch.Tensor, right: torch.Tensor, max_disparity: int) -> torch.Tensor:
        """Similarity volume ``(B, D+1, H, W)`` of whole images ``(B, 1, H, W)``."""
        return self.metric.cost_volume(left, right, max_disparity)

    def _evaluate(self, batch: dict, metric: MeanMetric, prefix: str) -> dict:
        left = batch["left"][:, None] if batch["left"].dim() == 3 else batch["left"]
        right = batch["right"][:, None] if batch["right"].dim() == 3 else batch["right"]
        max_disparity = int(batch["max_disparity"].reshape(-1)[0])
        volume = self(left, right, max_disparity)
        pred = wta_disparity(volume)
        result = {"name": batch.get("name"), "disparity": pred}
        if "disparity" in batch:
            bad, count = bad_pixel_counts(pred, batch["disparity"], batch["nonocc"], self.wta_threshold)
            if count == 0:
                log.warning("%s: no valid ground-truth pixel, left out of %s/wta_error", batch.get("name"), prefix)
            else:
                # weighted by pixel count: the error of the whole set, as the paper pools pixels
                metric.update(bad.float() / count * 100.0, weight=count.float())
                result["wta_error"] = float(bad) / float(count) * 100.0
            # logged in percent, as the paper's tables
            self.log(f"{prefix}/wta_error", metric, batch_size=1, prog_bar=prefix == "val")
        return result

    def validation_step(self, batch: dict, batch_idx: int) -> dict:
        return self._evaluate(batch, self.val_wta, "val")

    def test_step(self, batch: dict, batch_idx: int) -> dict:
        return self._evaluate(batch, self.test_wta, "test")

    def predict_step(self, batch: dict, batch_idx: int) -> dict:
        left = batch["left"][:, None] if batch["left"].dim() == 3 else batch["left"]
        right = batch["right"][:, None] if batch["right"].dim() == 3 else batch["right"]
        max_disparity = int(batch["max_disparity"].reshape(-1)[0])
        volume = self(left, right, max_disparity)
        return {"name": batch.get("name"), "disparity": wta_disparity(volume)}
