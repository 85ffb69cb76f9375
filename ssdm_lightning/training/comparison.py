"""Before/after comparison printed at the end of ``ssdm fit``: untrained, trained, hand-crafted baselines."""

from __future__ import annotations

import json
import math
from pathlib import Path

import lightning as L
import torch

import zoo
from ssdm_lightning.evaluation.metrics import BadPixelRate, LRConsistentShare, lr_consistent_share_of
from ssdm_lightning.inference import wta_disparities
from ssdm_lightning.strategies import strategy_name
from ssdm_lightning.training.module import pair_images
from ssdm_lightning.training.progress import say
from zoo.registry import init_arguments

__all__ = ["WTAComparison", "baseline_metric", "evaluate_pairs", "evaluate_wta", "starting_point"]


def starting_point(hparams, ckpt_path: str | None) -> str:
    """The label of the network a fit starts from. Lightning restores a checkpoint's weights before
    ``on_fit_start`` but its step only after, so ``global_step == 0`` cannot tell a fresh network from a
    resumed one: the checkpoint path and ``pretrained`` can."""
    net = zoo.metric_name(hparams.net)
    if ckpt_path:
        return f"{net} at resume ({Path(ckpt_path).name})"
    if hparams.get("pretrained"):
        return f"{net} pretrained ({hparams.pretrained})"
    return f"{net} untrained"


@torch.no_grad()
def evaluate_pairs(
    metric: zoo.StereoMetric,
    loader,
    threshold: float = 3.0,
    device: torch.device | None = None,
    error_only: bool = False,
    max_unlabelled: int | None = None,
) -> dict[str, float]:
    """``{"wta_error": ..., "wta_lr_consistent": ..., "pairs": N}`` of ``metric`` over the pairs of ``loader``.

    ``wta_error``: the mean of the per-image WTA errors in percent over non-occluded valid pixels of the pairs
    with GT, as ``val/wta_error`` (NaN where no pair has GT). ``wta_lr_consistent``: the mean per-image share in
    percent of left-right consistent WTA pixels (:func:`~ssdm_lightning.evaluation.metrics.lr_consistent_share`) over the
    ``pairs`` evaluated, as ``val/wta_lr_consistent``. Pairs without GT are skipped after the first
    ``max_unlabelled`` of them. ``error_only``: the WTA error alone (the share NaN, ``pairs`` 0), the pairs
    without GT not even embedded.
    """
    was_training = metric.training
    metric.eval()
    # one process evaluates alone: no sync with the others (a collective would wait for them forever)
    rate = BadPixelRate(threshold, sync_on_compute=False)
    share = LRConsistentShare(sync_on_compute=False)
    unlabelled = 0
    for batch in loader:
        if "disparity" not in batch:
            if error_only or (max_unlabelled is not None and unlabelled >= max_unlabelled):
                continue
            unlabelled += 1
        left, right, max_disparity = pair_images(batch)
        if device is not None:
            left, right = left.to(device), right.to(device)
        # in bands of rows where a whole volume would not fit in memory: the same maps
        disparity, disparity_right = wta_disparities(metric, left, right, max_disparity)
        if not error_only:
            share.update(lr_consistent_share_of(disparity, disparity_right, max_disparity + 1).cpu())
        if "disparity" in batch:
            mask = batch["nonocc"] if "nonocc" in batch else batch["valid"]
            rate.update(disparity.cpu(), batch["disparity"], mask)
    metric.train(was_training)
    return {
        "wta_error": 100.0 * float(rate.compute()) if rate.update_count else float("nan"),
        "wta_lr_consistent": 100.0 * float(share.compute()) if share.update_count else float("nan"),
        "pairs": int(share.image_count),
    }


def evaluate_wta(metric: zoo.StereoMetric, loader, threshold: float = 3.0, device: torch.device | None = None) -> float:
    """WTA error in percent of ``metric`` over the pairs of ``loader`` with GT (:func:`evaluate_pairs`)."""
    return evaluate_pairs(metric, loader, threshold, device, error_only=True)["wta_error"]


def baseline_metric(name: str, preset: str, receptive_field: int) -> zoo.StereoMetric:
    """The parameter-free baseline ``name`` (``"ad"``, ``"census"``) whose window is the network's patch
    (``receptive_field``), so a 9x9 network trained with the ``middlebury`` preset is compared with AD 9x9, not
    the preset's 11x11; the preset's window where the patch is no odd side of at least 3 (census's smallest) or
    the baseline has no window."""
    takes_window = "window" in init_arguments(zoo.MODELS.lookup(name))
    if takes_window and receptive_field >= 3 and receptive_field % 2 == 1:
        return zoo.get_model(name, preset=preset, window=receptive_field)
    return zoo.get_model(name, preset=preset)


class WTAComparison(L.Callback):
    """Measures the WTA error of the untrained network and of parameter-free baselines when ``fit`` starts,
    and of the trained network when it ends, on the same validation pixels; prints a table and writes
    ``comparison.json`` into the run folder. Beside it, on every validation pair with GT and the first
    ``max_unlabelled`` without, the left-right consistent share of each WTA (``comparison_lr_consistent.json``):
    where no pair has GT (a user's own rig) it is the table's only column, the one sign without labels that
    training did something.

    Args:
        baselines: zoo names of parameter-free costs to compare with (``ad``, ``census``).
        max_unlabelled: validation pairs without GT measured (the first ones; every pair with GT is):
            without GT every training pair validates, and thousands would make the comparison the longest
            part of a short fit.
    """

    def __init__(self, baselines: list[str] | None = None, max_unlabelled: int = 8) -> None:
        self.baselines = ["ad"] if baselines is None else list(baselines)
        self.max_unlabelled = max_unlabelled
        self.results: dict[str, float] = {}
        self.consistent: dict[str, float] = {}
        self.pairs = 0

    def _measure(self, label: str, metric: zoo.StereoMetric, pl_module: L.LightningModule, trainer: L.Trainer) -> None:
        measured = evaluate_pairs(
            metric,
            self._loader(trainer),
            pl_module.hparams.wta_threshold,
            pl_module.device,
            max_unlabelled=self.max_unlabelled,
        )
        self.results[label], self.consistent[label] = measured["wta_error"], measured["wta_lr_consistent"]
        self.pairs = measured["pairs"]

    def _loader(self, trainer: L.Trainer):
        datamodule = trainer.datamodule
        return None if datamodule is None else datamodule.val_dataloader()

    def on_fit_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.global_rank != 0 or self._loader(trainer) is None:
            return
        hp = pl_module.hparams
        self.results, self.consistent = {}, {}
        self._measure(starting_point(hp, trainer.ckpt_path), pl_module.metric, pl_module, trainer)
        for name in self.baselines:
            baseline = baseline_metric(name, hp.preset, pl_module.metric.receptive_field).to(pl_module.device)
            self._measure(f"{name} {baseline.receptive_field}x{baseline.receptive_field}", baseline, pl_module, trainer)

    def on_fit_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        log_dir = trainer.log_dir  # a collective under DDP: every process asks
        if trainer.global_rank != 0 or self._loader(trainer) is None:
            return
        hp = pl_module.hparams
        label = f"{zoo.metric_name(hp.net)} trained ({strategy_name(pl_module.strategy)}, {trainer.global_step} steps)"
        self._measure(label, pl_module.metric, pl_module, trainer)
        # None, not NaN, where nothing was measured: NaN is not JSON and strict readers reject it
        measured = {k: (None if math.isnan(v) else v) for k, v in self.results.items()}
        consistent = {k: (None if math.isnan(v) else v) for k, v in self.consistent.items()}
        width = max(len(k) for k in self.results)
        share_head = f"left-right consistent (% of pixels, no GT needed; {self.pairs} pairs)"
        if all(v is None for v in measured.values()):
            # unlabelled validation pairs (a user's own rig, ETH3D two-view): no error can be measured, and a
            # table of NaN would read as a failure of the metric
            lines = [
                "no validation pair has ground truth, so no WTA error: each WTA's left-right consistent "
                "share instead (higher is better; it is not an error rate)",
                f"{'metric':<{width}}  {share_head}",
            ]
            lines += [f"{k:<{width}}  {v:6.2f}" for k, v in self.consistent.items()]
        else:
            error_head = f"WTA error (% of valid GT pixels off by > {hp.wta_threshold:g} px)"
            lines = [f"{'metric':<{width}}  {error_head}  {share_head}"]
            lines += [
                f"{k:<{width}}  {v:>{len(error_head)}.2f}  {self.consistent[k]:6.2f}" for k, v in self.results.items()
            ]
        say("[ssdm] " + "\n[ssdm] ".join(lines))
        if log_dir is not None:
            for name, values in (("comparison.json", measured), ("comparison_lr_consistent.json", consistent)):
                path = Path(log_dir) / name
                if not path.exists():
                    path.parent.mkdir(parents=True, exist_ok=True)
                    path.write_text(json.dumps(values, indent=2, allow_nan=False))
