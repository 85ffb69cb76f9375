"""``datamodules.lightning_compat`` on a real Trainer: one test per Lightning internal ssdm uses, so that a
Lightning release that renames or changes one fails here, by name, rather than in a user's run."""

from __future__ import annotations

import inspect

import lightning as L
import torch
from lightning.pytorch.callbacks import Callback, ModelCheckpoint
from lightning.pytorch.cli import LightningCLI
from torch.utils.data import DataLoader

from datamodules.lightning_compat import (
    CLIInternals,
    epoch_batches_done,
    last_saved_step,
    save_last_checkpoint,
    should_skip_saving_checkpoint,
)


class _Tiny(L.LightningModule):
    def __init__(self) -> None:
        super().__init__()
        self.layer = torch.nn.Linear(2, 1)

    def training_step(self, batch, batch_idx):
        return self.layer(batch).pow(2).mean()

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.1)

    def train_dataloader(self):
        return DataLoader(torch.ones(4, 2), batch_size=1)


def _trainer(tmp_path, callbacks, **kwargs) -> L.Trainer:
    return L.Trainer(
        default_root_dir=tmp_path,
        logger=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        callbacks=callbacks,
        **kwargs,
    )


class _Probe(Callback):
    def __init__(self, checkpoint: ModelCheckpoint | None = None) -> None:
        self.checkpoint, self.seen = checkpoint, []

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        entry = {"batch": batch_idx, "done": epoch_batches_done(trainer)}
        if self.checkpoint is not None:
            entry["skip"] = should_skip_saving_checkpoint(self.checkpoint, trainer)
            if trainer.global_step == 2:
                save_last_checkpoint(self.checkpoint, trainer)
            entry["saved"] = last_saved_step(self.checkpoint)
        self.seen.append(entry)


def test_epoch_batches_done_counts_the_batches_of_the_epoch(tmp_path):
    probe = _Probe()
    _trainer(tmp_path, [probe], max_epochs=2, enable_checkpointing=False).fit(_Tiny())
    # `ready` counts the current batch at on_train_batch_end; it restarts with each epoch; no restore
    assert [e["done"] for e in probe.seen] == [(False, k) for k in (1, 2, 3, 4)] * 2


def test_last_checkpoint_is_saved_at_the_step_asked(tmp_path):
    checkpoint = ModelCheckpoint(dirpath=tmp_path / "ckpt", save_last=True, every_n_train_steps=1000)
    probe = _Probe(checkpoint)
    _trainer(tmp_path, [checkpoint, probe], max_steps=3).fit(_Tiny())
    assert [e["saved"] for e in probe.seen] == [0, 2, 2]
    assert [e["skip"] for e in probe.seen] == [False, False, False]
    assert torch.load(tmp_path / "ckpt" / "last.ckpt", weights_only=True)["global_step"] >= 2


def test_fast_dev_run_is_a_reason_not_to_save(tmp_path):
    checkpoint = ModelCheckpoint(dirpath=tmp_path / "ckpt", save_last=True)
    probe = _Probe(checkpoint)
    _trainer(tmp_path, [checkpoint, probe], fast_dev_run=2).fit(_Tiny())
    assert probe.seen and all(e["skip"] for e in probe.seen)


def test_lightning_cli_reads_checkpoint_hyper_parameters_only_where_the_mixin_turns_it_off():
    # were another method to read them, the user's --model.* would again be replaced by the checkpoint's
    readers = [
        name
        for name, member in vars(LightningCLI).items()
        if callable(member) and "hyper_parameters" in inspect.getsource(member)
    ]
    assert readers in ([], ["_parse_ckpt_path"])  # [] before Lightning 2.5.5
    assert CLIInternals._parse_ckpt_path(None) is None


def test_lightning_cli_builds_the_trainer_through_the_method_the_mixin_routes():
    assert "self._instantiate_trainer(" in inspect.getsource(LightningCLI.instantiate_trainer)
    assert "_instantiate_trainer" in vars(CLIInternals)
