"""The LightningModule: one zoo metric trained by one learning strategy, evaluated by WTA error."""

from __future__ import annotations

import logging
import math
from pathlib import Path

import lightning as L
import torch
from torch import nn

import zoo
from datamodules.lines import batch_lines, line_groups
from ssdm_lightning.evaluation.metrics import (
    DisparityErrors,
    LRConsistentShare,
    bad_pixel_rate,
    lr_consistent_share_of,
)
from ssdm_lightning.evaluation.report import ResultsTable
from ssdm_lightning.inference import PredictOptions, evaluation_disparities, naming_pair, predict_pair
from ssdm_lightning.inference.weights import load_checkpoint, metric_from_checkpoint  # noqa: F401 (also its path)
from ssdm_lightning.pipeline import PipelineWorkspace, load_pipeline_config
from ssdm_lightning.strategies import Strategy, StrategyOutput, build_strategy, strategy_config, strategy_name
from ssdm_lightning.training.schedule import budget_fraction, check_lr_drop, scheduled_lr

__all__ = [
    "SSDMModule",
    "CheckpointMismatchError",
    "ConfigurationError",
    "NonFiniteError",
    "ARCHITECTURE_KEYS",
    "configured_metric",
    "pair_images",
    "metric_from_checkpoint",
]

log = logging.getLogger(__name__)


# the hyper-parameters that define the network: a checkpoint's weights fit only these
ARCHITECTURE_KEYS = ("net", "preset")


def _pair_names(batch: dict) -> str:
    """The names of a batch's pairs, for an error message (``?`` where the batch has none)."""
    names = batch.get("name")
    return ", ".join(map(str, names)) if names else "?"


def pair_images(batch: dict) -> tuple[torch.Tensor, torch.Tensor, int]:
    """``(left, right, max_disparity)`` of a whole-pair batch, images as ``(B, 1, H, W)``
    (``(B, H, W)`` batches get their channel axis)."""
    left, right = batch["left"], batch["right"]
    if left.dim() == 3:
        left, right = left[:, None], right[:, None]
    return left, right, int(batch["max_disparity"].reshape(-1)[0])


def _pretrained_settings(pretrained: str | None, net: object, preset: str) -> dict:
    """The weightless settings (e.g. ``guide_gamma``) shipped weights were trained with, for a net given by
    the shipped weights' own model name and preset: ``--model.pretrained mccnn_fst_mb_guided`` then builds the
    net those weights expect. An injected net keeps its own settings (see the pretrained check)."""
    if pretrained not in zoo.PRETRAINED:
        return {}
    entry = zoo.PRETRAINED[pretrained]
    model_name, kwargs = entry.model, entry.arguments
    if net != model_name or kwargs.get("preset") != preset:
        return {}
    return {k: v for k, v in kwargs.items() if k != "preset"}


def configured_metric(
    net: str | dict | zoo.StereoMetric, preset: str, pretrained: str | None = None
) -> zoo.StereoMetric:
    """The metric :class:`SSDMModule` builds from its ``net``, ``preset`` and ``pretrained`` arguments (also what
    the CLI compares with a checkpoint's): ``zoo.build_metric``, with a pretrained entry's weightless settings
    for a net given by the entry's model name."""
    settings = _pretrained_settings(pretrained, net, preset)
    return zoo.get_model(net, preset=preset, **settings) if settings else zoo.build_metric(net, preset)


def _same_shapes(metric: zoo.StereoMetric, model_name: str, kwargs: dict) -> bool:
    """Whether ``metric``'s weights have the names and shapes of zoo model ``model_name(**kwargs)``'s."""
    with torch.device("meta"):  # the architecture only: no weights allocated, no random draws
        reference = zoo.get_model(model_name, **kwargs).state_dict()
    mine = metric.state_dict()
    return mine.keys() == reference.keys() and all(mine[k].shape == reference[k].shape for k in mine)


class ConfigurationError(ValueError):
    """A configuration that cannot run (e.g. training a parameter-free baseline)."""


class CheckpointMismatchError(ConfigurationError):
    """A checkpoint whose architecture differs from the configured one."""


class NonFiniteError(FloatingPointError):
    """Training met a non-finite descriptor, similarity, loss or gradient; the weights were not updated."""


class SSDMModule(L.LightningModule):
    """A deep patch-similarity metric learned by a (semi-)supervised strategy.

    Args:
        net: zoo model name (``zoo.list_models()``).
        preset: ``"kitti"`` or ``"middlebury"`` (MC-CNN's layer counts and patch sizes).
        strategy: learning strategy (a loss, not Lightning's ``--trainer.strategy``): an object
            (``ContrastiveDP(margin=0.3)``; in a config ``class_path`` / ``init_args``) or a short name
            (``ssdm_lightning.strategies.list_strategies()``). Its arguments (margin mu, t_sup, t_occ, the
            supervised offsets) are its own; the hyper-parameters keep it as ``class_path`` / ``init_args``.
        lr: Adam learning rate (1e-4 in the paper).
        wta_threshold: a pixel is wrong when off by more than this (3 px).
        pipeline: MC-CNN post-processing after the metric: a preset (``kitti2012``, ``kitti2015``,
            ``middlebury``; ``middlebury_asw`` and ``middlebury_shift_asw``, deprecated, add adaptive support
            weights and shiftable windows) or a YAML file
            (``configs/pipeline/*.yaml``); None evaluates WTA only. Its error is
            logged as ``test/pipeline_error`` and its disparities are what ``ssdm predict`` writes. With
            ``pretrained`` weights, a preset takes the settings chosen for those weights on the validation
            pool (``zoo.pipeline_settings``); a YAML file is taken as written.
        pipeline_in_validation: also run the pipeline at every validation (slow on a CPU).
        keep_cost_volume: ``predict`` also returns the similarity volume (for ``--save_cost_volume``).
        pretrained: start from shipped weights (``zoo.list_pretrained()``, e.g. ``mccnn_fst_kitti``); they are
            loaded in ``setup``, before a checkpoint given with ``--ckpt_path`` (which then wins).
        lr_drop_at: lower the learning rate once this share of the training budget (``max_time`` or
            ``max_steps``, whichever is nearer its end) is spent, e.g. 0.8; None keeps it constant.
        lr_drop_factor: the learning rate after the drop is ``lr * lr_drop_factor``.
    """

    def __init__(
        self,
        net: str | zoo.StereoMetric = "mccnn_fst",
        preset: str = "kitti",
        strategy: Strategy | str = "contrastive_dp",
        lr: float = 1e-4,
        wta_threshold: float = 3.0,
        pipeline: str | None = None,
        pipeline_in_validation: bool = False,
        keep_cost_volume: bool = False,
        pretrained: str | None = None,
        lr_drop_at: float | None = None,
        lr_drop_factor: float = 0.1,
    ) -> None:
        super().__init__()
        try:
            self.strategy = build_strategy(strategy)
        except (ValueError, TypeError) as error:  # an unknown name or argument: the message lists the valid ones
            raise ConfigurationError(f"model.strategy: {error}") from None
        try:
            self.metric = configured_metric(net, preset, pretrained)
        except (ValueError, TypeError) as error:  # an unknown net or preset: the message lists the valid ones
            raise ConfigurationError(f"model.net {net!r}, model.preset {preset!r}: {error}") from None
        if getattr(self.metric, "preset", preset) != preset:  # an injected net carries its own
            raise ConfigurationError(
                f"model.net ({type(self.metric).__name__}) has preset {self.metric.preset!r} but model.preset is "
                f"{preset!r}; set --model.preset {self.metric.preset}"
            )
        # net and strategy as plain values (a checkpoint is read with weights_only=True), whatever form they
        # came in: the net by its name where it is the preset's model (zoo.metric_spec)
        self.save_hyperparameters(ignore=["net", "strategy"])
        self.save_hyperparameters(
            {**self.hparams, "net": zoo.metric_spec(self.metric), "strategy": strategy_config(self.strategy)}
        )
        if isinstance(lr, bool) or not isinstance(lr, (int, float)) or not math.isfinite(lr) or lr <= 0:
            raise ConfigurationError(f"model.lr must be a finite number > 0, got {lr!r}")
        try:
            check_lr_drop(lr_drop_at, lr_drop_factor)
        except ValueError as error:
            raise ConfigurationError(str(error)) from None
        self.wta_threshold = wta_threshold
        # similarities in [0, 1] become MC-CNN's -cos cost; others (minus a distance or a count) are negated
        self.pipeline_config = None
        self.pipeline_workspace = PipelineWorkspace()  # scratch volumes reused over a loop of images
        if pipeline is not None:
            try:
                # shipped weights carry the settings chosen for them on the validation pool (zoo.pipeline_settings)
                self.pipeline_config = load_pipeline_config(
                    pipeline, weights=pretrained, similarity=self.metric.similarity_kind
                )
            except (ValueError, OSError) as error:
                raise ConfigurationError(f"model.pipeline {pipeline!r}: {error}") from None
        self.eval_metrics = nn.ModuleDict(
            {
                f"{stage}_{source}": DisparityErrors(stage, source)
                for stage in ("val", "test")
                for source in ("wta", "pipeline")
            }
        )
        # measured on every pair, GT or not: the one number a user's unlabelled validation pairs give
        self.lr_consistency = nn.ModuleDict({stage: LRConsistentShare() for stage in ("val", "test")})
        if pretrained is not None:
            if pretrained not in zoo.list_pretrained():
                raise ConfigurationError(
                    f"unknown pretrained metric {pretrained!r}; valid: {', '.join(zoo.list_pretrained())}"
                )
            entry = zoo.PRETRAINED[pretrained]
            model_name, kwargs = entry.model, entry.arguments
            # the same model and preset, by name or injected with settings that hold no weights of their own
            # (e.g. an MC-CNN fst's pool_radius): what load_state_dict in setup will take
            if (model_name, kwargs.get("preset")) != (self.net_name, preset) or not _same_shapes(
                self.metric, model_name, kwargs
            ):
                # the shipped weights that do fit the net asked for (mccnn_fst_kitti changed nets on 2026-12-23)
                fitting = [name for name, entry in zoo.PRETRAINED.items() if entry.model == self.net_name]
                hint = f" (shipped weights for {self.net_name}: {', '.join(fitting)})" if fitting else ""
                raise ConfigurationError(
                    f"pretrained {pretrained!r} is {model_name} with preset {kwargs.get('preset')!r}; "
                    f"set --model.net {model_name} --model.preset {kwargs.get('preset')}{hint}"
                )
        self._pretrained_loaded = False
        # what predict_step writes beside the map (configure_prediction); the defaults of `ssdm predict`
        self.predict_options = PredictOptions()
        self.results = ResultsTable()
        self.last_train_output: dict = {}

    @property
    def net_name(self) -> str:
        """The metric's zoo name (``"mccnn_fst"``), also for an injected net with other settings."""
        return zoo.metric_name(self.metric)

    # -- set-up checks --------------------------------------------------------------------------------
    def setup(self, stage: str) -> None:
        if self.hparams.pretrained is not None and not self._pretrained_loaded:
            # weights are read here, not in __init__; a --ckpt_path checkpoint is restored after setup
            self.metric.load_state_dict(zoo.pretrained(self.hparams.pretrained).state_dict())
            self._pretrained_loaded = True
        self.check_setup(stage)

    def check_setup(self, stage: str, datamodule=None) -> None:
        """Raise :class:`ConfigurationError` for a configuration that cannot run ``stage`` (no file is read:
        the CLI calls it before it writes a run folder); ``datamodule`` defaults to the trainer's."""
        if stage == "fit" and not self.metric.trainable:
            raise ConfigurationError(
                f"model {self.net_name!r} has no parameters to train; evaluate it with `ssdm test` instead"
            )
        if datamodule is None:
            datamodule = getattr(self._attached_trainer(), "datamodule", None)
        strip = getattr(datamodule, "strip_height", None)
        if stage == "fit" and strip is not None and strip < self.metric.receptive_field:
            raise ConfigurationError(
                f"data.strip_height {strip} is shorter than the receptive field {self.metric.receptive_field} of "
                f"{self.net_name} (preset {self.hparams.preset})"
            )

    def _attached_trainer(self) -> L.Trainer | None:
        """The trainer, or None where the module runs without one (``self.trainer`` raises then)."""
        try:
            return self.trainer
        except RuntimeError:
            return None

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        # a checkpoint of another architecture fails here, in one sentence, before any weight is loaded
        saved = checkpoint.get("hyper_parameters", {})
        for key in ARCHITECTURE_KEYS:
            if key in saved and saved[key] != self.hparams[key]:
                fix = (
                    f"pass --model.{key} {saved[key]}"
                    if isinstance(saved[key], str)
                    else f"give model.{key} the checkpoint's class_path / init_args"
                )
                raise CheckpointMismatchError(
                    f"checkpoint was trained with {key}={saved[key]!r}, but this run has {key}={self.hparams[key]!r}; {fix}"
                )

    def configure_optimizers(self) -> torch.optim.Optimizer:
        return torch.optim.Adam(self.metric.parameters(), lr=self.hparams.lr)

    def on_train_batch_start(self, batch, batch_idx: int) -> None:
        if self.hparams.get("lr_drop_at") is None:  # (a checkpoint from before the schedule has no key)
            return
        # from the share of the budget spent, at every step: a resumed run takes up the same rate
        lr = scheduled_lr(
            self.hparams.lr, budget_fraction(self.trainer), self.hparams.lr_drop_at, self.hparams.lr_drop_factor
        )
        for optimizer in self.trainer.optimizers:
            for group in optimizer.param_groups:
                group["lr"] = lr
        self.log("train/lr", lr, on_step=True, on_epoch=False)

    # -- training -------------------------------------------------------------------------------------
    @staticmethod
    def _non_finite(named: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """One bool per quantity: holds a NaN or +inf (the bands' -inf marks cells outside the band, which the
        strategies mask; a NaN similarity would be masked the same way and train to a silent loss of 0)."""
        return {name: (torch.isnan(t) | torch.isposinf(t)).any() for name, t in named.items()}

    def _group_loss(
        self, group: dict, checks: dict[str, torch.Tensor] | None = None
    ) -> tuple[StrategyOutput, torch.Tensor]:
        """The strategy's output on one group of line blocks (one pair), and its ``S(r, +)`` band.

        With a strategy that selects its cells (all of this package's), the bands are computed without
        autograd, the strategy picks the cells its hinges read, and only those are recomputed from the
        descriptors with autograd (:mod:`ssdm_lightning.strategies.terms`): the same loss and gradients,
        without the band's backward. Other strategies get bands with autograd and their ``forward``.
        """
        max_disparity = int(group["max_disparity"])
        lines = group["rows"].numel()
        block_height = lines // group["reference"].shape[0]
        metric, strategy = self.metric, self.strategy
        descriptors = {
            "ref": metric.embed_blocks(group["reference"], "left", block_height),
            "pos": metric.embed_blocks(group["positive"], "right", block_height),
        }
        if strategy.needs_negatives:
            descriptors["neg"] = metric.embed_blocks(group["negative"], "right", block_height)
        disparity = valid = None
        if strategy.needs_ground_truth:
            if "disparity" not in group:
                raise ConfigurationError(
                    f"strategy {strategy_name(strategy)!r} needs ground truth, but the training pairs have none"
                )
            disparity, valid = group["disparity"], group["valid"]
        pairs = {"ref_pos": ("ref", "pos"), "ref_neg": ("ref", "neg"), "neg_pos": ("neg", "pos")}
        names = list(pairs) if strategy.needs_negatives else ["ref_pos"]
        if checks is not None:
            checks.update(self._non_finite({f"descriptors ({k})": v.detach() for k, v in descriptors.items()}))
        if getattr(strategy, "selects", False):
            with torch.no_grad():
                bands = [
                    metric.similarity(descriptors[a], descriptors[b], max_disparity) for a, b in map(pairs.get, names)
                ]
            if checks is not None:
                checks.update(self._non_finite({f"similarities ({n})": b for n, b in zip(names, bands)}))
            terms = strategy.select(*bands, disparity=disparity, valid=valid)

            def read(band: str, line: torch.Tensor, i: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
                a, b = pairs[band]
                return metric.cell_similarity(descriptors[a], descriptors[b], line, i, d)

            return terms.loss(read), bands[0]
        bands = [metric.similarity(descriptors[a], descriptors[b], max_disparity) for a, b in map(pairs.get, names)]
        if checks is not None:
            checks.update(self._non_finite({f"similarities ({n})": b.detach() for n, b in zip(names, bands)}))
        bands += [None] * (3 - len(bands))
        return strategy(*bands, disparity=disparity, valid=valid), bands[0]

    def training_step(self, batch: dict | list, batch_idx: int) -> torch.Tensor:
        # a batch is a list of groups (blocks of lines of one pair each); each group's loss is its strategy's
        # mean over its lines, and the batch's loss their mean weighted by lines (one group: that loss)
        groups = line_groups(batch)
        total = batch_lines(groups)
        loss = None
        diagnostics: dict[str, torch.Tensor] = {}
        checked: list[tuple[dict, dict[str, torch.Tensor]]] = []
        for group in groups:
            checks: dict[str, torch.Tensor] = {}
            out, sim_ref_pos = self._group_loss(group, checks)
            checked.append((group, checks))
            share = group["rows"].numel() / total
            loss = out.loss * share if loss is None else loss + out.loss * share
            for name, value in out.diagnostics.items():
                if isinstance(value, torch.Tensor) and value.dim() == 0:
                    diagnostics[name] = diagnostics.get(name, 0.0) + value.detach().float() * share
            last = (group, out, sim_ref_pos)
        self._stop_if_non_finite(loss, checked, batch_idx)
        self.log("train/loss", loss, prog_bar=True, batch_size=total)
        for name, value in diagnostics.items():
            self.log(f"train/{name}", value, batch_size=total)
        _, out, sim_ref_pos = last
        self.last_train_output = {"sim_ref_pos": sim_ref_pos.detach(), "diagnostics": out.diagnostics}
        return loss

    def _stop_if_non_finite(
        self, loss: torch.Tensor, checked: list[tuple[dict, dict[str, torch.Tensor]]], batch_idx: int
    ) -> None:
        """Raise :class:`NonFiniteError` naming the step, the pair and the first non-finite quantity, before
        the optimizer step could spread it into the weights (one device sync per step when all is finite)."""
        flags = [flag for _, checks in checked for flag in checks.values()] + [~torch.isfinite(loss.detach())]
        if not bool(torch.stack(flags).any()):
            return
        group, what = checked[-1][0], f"loss {loss.item()}"
        for candidate, checks in checked:
            bad = [name for name, flag in checks.items() if bool(flag)]
            if bad:
                group, what = candidate, bad[0]
                break
        raise NonFiniteError(
            f"non-finite {what} at global step {self.global_step} (batch {batch_idx}, pair index "
            f"{int(group.get('pair_index', -1))}, rows {group['rows'][:8].tolist()}...); training stopped before "
            "the weights changed, the last checkpoint is kept: lower --model.lr"
        )

    def on_before_optimizer_step(self, optimizer: torch.optim.Optimizer) -> None:
        # a NaN gradient would turn every weight to NaN in this step; with fp16's loss scaling an inf gradient
        # is expected (the scaler skips that step), so only then is the check left to the scaler
        if getattr(self.trainer.precision_plugin, "scaler", None) is not None:
            return
        grads = [p.grad.detach() for p in self.metric.parameters() if p.grad is not None]
        if not grads:
            return
        norm = torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g.float()) for g in grads]))
        if not bool(torch.isfinite(norm)):
            raise NonFiniteError(
                f"non-finite gradient norm {norm.item()} at global step {self.global_step}; training stopped "
                "before the weights changed, the last checkpoint is kept: lower --model.lr"
            )

    # -- evaluation -----------------------------------------------------------------------------------
    def forward(self, left: torch.Tensor, right: torch.Tensor, max_disparity: int) -> torch.Tensor:
        """Similarity volume ``(B, D+1, H, W)`` of whole images ``(B, 1, H, W)``."""
        return self.metric.cost_volume(left, right, max_disparity)

    def _disparities(self, batch: dict, with_pipeline: bool) -> dict:
        """WTA disparities of both views (``"wta"``, ``"wta_right"``) and the pipeline's (``"pipeline"``)
        ``(B, H, W)`` of a whole-pair batch: :func:`~ssdm_lightning.inference.pair.evaluation_disparities`,
        the path ``ssdm predict`` takes too."""
        left, right, max_disparity = pair_images(batch)
        config = self.pipeline_config if with_pipeline else None
        hint = "downscale the pairs, lower max_disparity, or predict them with `ssdm predict --band_rows N`"
        with naming_pair(_pair_names(batch)):
            return evaluation_disparities(
                self.metric, left, right, max_disparity, config, self.pipeline_workspace, hint=hint
            )

    def _evaluate(self, batch: dict, stage: str) -> dict:
        with_pipeline = stage == "test" or self.hparams.pipeline_in_validation
        result = self._disparities(batch, with_pipeline)
        names = batch.get("name")
        shares = lr_consistent_share_of(result["wta"], result["wta_right"], pair_images(batch)[2] + 1)
        self.lr_consistency[stage].update(shares)
        row: dict[str, float] = {}
        if "disparity" in batch:
            gt, valid, nonocc = batch["disparity"], batch["valid"], batch.get("nonocc")
            for source in ("wta", "pipeline"):
                if source not in result:
                    continue
                metrics = self.eval_metrics[f"{stage}_{source}"]
                metrics.update(result[source], gt, valid, nonocc, names)
                mask = valid if nonocc is None else nonocc
                row[f"{source}_error"] = float(bad_pixel_rate(result[source], gt, mask, self.wta_threshold, names)[0])
                # every GT pixel, occluded ones included: what a user sees of a dense map (the pools' second score)
                row[f"{source}_error_all"] = float(
                    bad_pixel_rate(result[source], gt, valid, self.wta_threshold, names)[0]
                )
        row["wta_lr_consistent"] = float(shares[0])
        if stage == "test":
            self.results.add(names[0] if names else f"pair{len(self.results.rows)}", **row)
        return row

    def _log_metrics(self, stage: str) -> None:
        sources = ["wta"]
        if self.pipeline_config is not None and (stage == "test" or self.hparams.pipeline_in_validation):
            sources.append("pipeline")
        # the same sources on every process: compute() is a collective under DDP
        for source in sources:
            metrics = self.eval_metrics[f"{stage}_{source}"]
            values = metrics.compute()  # synced across processes
            for name, value in values.items():
                # NaN: no pixel of that kind had GT (an unlabelled folder, no non-occluded mask). Left out, not
                # logged, so `ssdm validate` / `test` tables and TensorBoard show what was measured; the same
                # on every process after the sync
                if torch.isfinite(value):
                    self.log(name, value, prog_bar=name == metrics.headline, sync_dist=False)
            metrics.reset()
        share = self.lr_consistency[stage].compute()  # on every process, like the others: a collective
        if torch.isfinite(share):  # NaN: no pair at all (the same on every process after the sync)
            self.log(f"{stage}/wta_lr_consistent", share, sync_dist=False)
        self.lr_consistency[stage].reset()

    def validation_step(self, batch: dict, batch_idx: int) -> dict:
        return self._evaluate(batch, "val")

    def on_validation_epoch_end(self) -> None:
        self.pipeline_workspace.clear()  # free the pipeline's scratch volumes between evaluations
        self._log_metrics("val")

    def on_predict_epoch_end(self) -> None:
        self.pipeline_workspace.clear()

    def on_test_epoch_start(self) -> None:
        sources = ["wta"] + (["pipeline"] if self.pipeline_config is not None else [])
        # bad-3 on non-occluded pixels (the paper's), then on every GT pixel
        columns = [f"{s}_error" for s in sources] + [f"{s}_error_all" for s in sources] + ["wta_lr_consistent"]
        # a parameter-free baseline (ad, census) was trained by no strategy: its name alone
        title = f"{self.net_name} ({strategy_name(self.strategy)})" if self.metric.trainable else self.net_name
        self.results = ResultsTable(columns, title=title)

    def test_step(self, batch: dict, batch_idx: int) -> dict:
        return self._evaluate(batch, "test")

    def on_test_epoch_end(self) -> None:
        self.pipeline_workspace.clear()
        self._log_metrics("test")
        trainer = self._attached_trainer()
        log_dir = trainer.log_dir if trainer is not None else None  # a collective under DDP
        if self.trainer.global_rank != 0 or not self.results.rows:
            return
        print(self.results.format(), flush=True)
        if not any("wta_error" in row for row in self.results.rows):
            print(
                "[ssdm] no test pair has ground truth, so every error is nan; wta_lr_consistent is the share of "
                "left-right consistent WTA pixels (higher is better; it is not an error rate)",
                flush=True,
            )
        if log_dir is not None:
            folder = Path(log_dir)
            folder.mkdir(parents=True, exist_ok=True)
            # a run folder shared by several tests (no logger) gets test_results-2, -3...: never overwritten
            stem, k = "test_results", 1
            while (folder / f"{stem}.csv").exists() or (folder / f"{stem}.json").exists():
                k += 1
                stem = f"test_results-{k}"
            csv_path = self.results.write_csv(folder / f"{stem}.csv")
            self.results.write_json(folder / f"{stem}.json")
            # Lightning's own table (and TensorBoard) shows the same rates as fractions of the pixels
            print(
                f"[ssdm] test table written to {csv_path} and .json; the logged test/* error rates are "
                "fractions (0.05 means 5 %), EPE in px",
                flush=True,
            )

    def configure_prediction(self, options: PredictOptions, keep_cost_volume: bool | None = None) -> None:
        """How ``predict_step`` turns a pair into a map: the dense fill, the mask's thresholds, bands and
        precision (``ssdm predict``'s options, :class:`~ssdm_lightning.inference.PredictOptions`), and whether
        it also returns the similarity volume (None keeps ``keep_cost_volume`` as constructed)."""
        if not isinstance(options, PredictOptions):
            raise TypeError(f"options must be a PredictOptions, got {type(options).__name__}")
        self.predict_options = options
        if keep_cost_volume is not None:
            self.hparams.keep_cost_volume = bool(keep_cost_volume)

    def predict_step(self, batch: dict, batch_idx: int) -> dict:
        # one code path with ssdm_lightning.disparity(): the same numbers from Python and from `ssdm predict`
        left, right, max_disparity = pair_images(batch)
        options = self.predict_options
        with naming_pair(_pair_names(batch)):
            result = predict_pair(
                self.metric, left, right, max_disparity, self.pipeline_config, options, self.metric.similarity_kind,
                self.pipeline_workspace, keep_volume=self.hparams.keep_cost_volume,
            )  # fmt: skip
        out = {
            "name": batch.get("name"),
            "disparity": result.disparity,
            # dense: the file holds every pixel; sparse: only the valid ones (the mask is written either way)
            "valid": torch.ones_like(result.mask) if options.dense else result.mask,
            "mask": result.mask,
            "max_disparity": max_disparity,
            "seconds": result.seconds,
        }
        if self.hparams.keep_cost_volume:
            out["cost_volume"] = result.cost_volume
        return out
