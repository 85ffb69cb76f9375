"""Before/after comparison printed at the end of ``ssdm fit``: untrained, trained, hand-crafted baselines."""

from __future__ import annotations

import json
import math
from pathlib import Path

import lightning as L
import torch

import zoo

from .module import pair_images
from .progress import say
from .strategies import strategy_name
from .metrics import BadPixelRate, wta_disparity

__all__ = ["WTAComparison", "evaluate_wta", "starting_point"]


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
def evaluate_wta(metric: zoo.StereoMetric, loader, threshold: float = 3.0, device: torch.device | None = None) -> float:
    """WTA error in percent of ``metric`` over the pairs of ``loader`` with GT: the mean of the per-image
    errors over non-occluded valid pixels, as ``val/wta_error``."""
    was_training = metric.training
    metric.eval()
    # one process evaluates alone: no sync with the others (a collective would wait for them forever)
    rate = BadPixelRate(threshold, sync_on_compute=False)
    for batch in loader:
        if "disparity" not in batch:
            continue
        left, right, max_disparity = pair_images(batch)
        if device is not None:
            left, right = left.to(device), right.to(device)
        volume = metric.cost_volume(left, right, max_disparity)
        mask = batch["nonocc"] if "nonocc" in batch else batch["valid"]
        rate.update(wta_disparity(volume).cpu(), batch["disparity"], mask)
    metric.train(was_training)
    return 100.0 * float(rate.compute()) if rate.update_count else float("nan")


class WTAComparison(L.Callback):
    """Measures the WTA error of the untrained network and of parameter-free baselines when ``fit`` starts,
    and of the trained network when it ends, on the same validation pixels; prints a table and writes
    ``comparison.json`` into the run folder.

    Args:
        baselines: zoo names of parameter-free costs to compare with (``ad``, ``census``).
    """

    def __init__(self, baselines: list[str] | None = None) -> None:
        self.baselines = ["ad"] if baselines is None else list(baselines)
        self.results: dict[str, float] = {}

    def _loader(self, trainer: L.Trainer):
        datamodule = trainer.datamodule
        return None if datamodule is None else datamodule.val_dataloader()

    def on_fit_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.global_rank != 0 or self._loader(trainer) is None:
            return
        hp = pl_module.hparams
        self.results = {starting_point(hp, trainer.ckpt_path): evaluate_wta(
            pl_module.metric, self._loader(trainer), hp.wta_threshold, pl_module.device)}
        for name in self.baselines:
            baseline = zoo.get_model(name, preset=hp.preset).to(pl_module.device)
            label = f"{name} {baseline.receptive_field}x{baseline.receptive_field}"
            self.results[label] = evaluate_wta(baseline, self._loader(trainer), hp.wta_threshold, pl_module.device)

    def on_fit_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        log_dir = trainer.log_dir  # a collective under DDP: every process asks
        if trainer.global_rank != 0 or self._loader(trainer) is None:
            return
        hp = pl_module.hparams
        label = f"{zoo.metric_name(hp.net)} trained ({strategy_name(pl_module.strategy)}, {trainer.global_step} steps)"
        self.results[label] = evaluate_wta(
            pl_module.metric, self._loader(trainer), hp.wta_threshold, pl_module.device
        )
        # None, not NaN, where nothing was measured: NaN is not JSON and strict readers reject it
        measured = {k: (None if math.isnan(v) else v) for k, v in self.results.items()}
        if all(v is None for v in measured.values()):
            # unlabelled validation pairs (a user's own rig, ETH3D two-view): no error can be measured, and a
            # table of NaN would read as a failure of the metric
            say("[ssdm] WTA comparison skipped: no validation pair has ground truth")
        else:
            width = max(len(k) for k in self.results)
            lines = [f"{'metric':<{width}}  WTA error (% of valid GT pixels off by > {hp.wta_threshold:g} px)"]
            lines += [f"{k:<{width}}  {v:6.2f}" for k, v in self.results.items()]
            say("[ssdm] " + "\n[ssdm] ".join(lines))
        if log_dir is not None:
            path = Path(log_dir) / "comparison.json"
            if not path.exists():
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(json.dumps(measured, indent=2, allow_nan=False))
