"""Every trainable zoo model x every strategy trains a few steps on generated data."""

from __future__ import annotations

import pytest
import torch

import zoo
from datamodules import SyntheticDataModule
from ssdm_lightning.strategies import list_strategies
from ssdm_lightning.training.module import SSDMModule

TRAINABLE = [name for name in zoo.list_models() if zoo.get_model(name).trainable]


def test_the_zoo_has_trainable_and_fixed_models():
    assert set(TRAINABLE) == {"mccnn_fst", "mccnn_fst_skip", "mccnn_acrt", "l2_embedding", "siamese_unshared"}


@pytest.mark.parametrize("strategy", list_strategies())
@pytest.mark.parametrize("net", TRAINABLE)
def test_fit_a_few_steps(net, strategy, cpu_trainer):
    torch.manual_seed(0)
    module = SSDMModule(net=net, strategy=strategy, lr=1e-2)
    before = {k: v.clone() for k, v in module.metric.state_dict().items()}
    data = SyntheticDataModule(
        height=24,
        width=40,
        max_disparity=6,
        lines_per_batch=2,
        batches_per_epoch=2,
        strip_height=module.metric.receptive_field,
    )
    trainer = cpu_trainer(max_steps=2, limit_val_batches=1)
    trainer.fit(module, data)
    assert trainer.global_step == 2
    assert torch.isfinite(trainer.callback_metrics["train/loss"])
    assert torch.isfinite(trainer.callback_metrics["val/wta_error"])
    changed = [k for k, v in module.metric.state_dict().items() if not torch.equal(v, before[k])]
    assert changed, "no parameter moved"
