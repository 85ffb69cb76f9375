"""Guarded numerics and reproducible runs."""

from __future__ import annotations

import lightning as L
import pytest
import torch

from datamodules import SyntheticDataModule
from ssdm_lightning.strategies import StrategyOutput, list_strategies
from ssdm_lightning.training.module import SSDMModule


def _batch(lines: int, width: int, max_disparity: int, flat: bool = False) -> dict:
    gen = torch.Generator().manual_seed(0)
    make = (
        (lambda: torch.zeros(lines, 1, 9, width)) if flat else (lambda: torch.randn(lines, 1, 9, width, generator=gen))
    )
    batch = {
        "reference": make(),
        "positive": make(),
        "negative": make(),
        "rows": torch.arange(lines),
        "max_disparity": torch.tensor(max_disparity),
        "pair_index": torch.tensor(0),
        "disparity": torch.full((lines, width), 2.0),
        "valid": torch.ones(lines, width, dtype=torch.bool),
    }
    return batch


@pytest.mark.parametrize("strategy", list_strategies())
@pytest.mark.parametrize("flat, width, max_disparity", [(True, 24, 4), (False, 12, 11), (True, 12, 11)])
def test_finite_loss_and_gradients(strategy, flat, width, max_disparity):
    torch.manual_seed(0)
    module = SSDMModule(strategy=strategy)
    loss = module.training_step(_batch(3, width, max_disparity, flat), 0)
    assert torch.isfinite(loss)
    loss.backward()
    for name, param in module.metric.named_parameters():
        assert param.grad is None or torch.isfinite(param.grad).all(), name


@pytest.mark.parametrize("strategy", list_strategies())
def test_groups_of_blocks_weigh_their_losses_by_lines(strategy):
    torch.manual_seed(0)
    module = SSDMModule(strategy=strategy)
    gen = torch.Generator().manual_seed(1)

    def group(blocks: int, k: int, width: int, max_disparity: int) -> dict:
        make = lambda: torch.randn(blocks, 1, k + 8, width, generator=gen)  # noqa: E731
        n = blocks * k
        return {
            "reference": make(),
            "positive": make(),
            "negative": make(),
            "rows": torch.arange(n) + 4,
            "max_disparity": torch.tensor(max_disparity),
            "pair_index": torch.tensor(0),
            "disparity": torch.full((n, width), 2.0),
            "valid": torch.ones(n, width, dtype=torch.bool),
        }

    # two pairs of different sizes and ranges in one batch: 3 lines and 6 lines
    groups = [group(1, 3, 20, 5), group(3, 2, 28, 7)]
    with torch.no_grad():
        torch.manual_seed(7)  # the supervised baseline draws its samples: the same draws both ways
        each = [module.training_step(g, 0) for g in groups]
        torch.manual_seed(7)
        both = module.training_step(groups, 0)
    torch.testing.assert_close(both, (3 * each[0] + 6 * each[1]) / 9)


class _NaNStrategy(torch.nn.Module):
    needs_negatives = False
    needs_ground_truth = False

    def forward(self, sim_ref_pos, *args, **kwargs):
        return StrategyOutput(sim_ref_pos.sum() * float("nan"))


def test_nan_loss_stops_training_before_weights_change(cpu_trainer):
    module = SSDMModule()
    module.strategy = _NaNStrategy()
    before = {k: v.clone() for k, v in module.metric.state_dict().items()}
    trainer = cpu_trainer(max_steps=3, limit_val_batches=0)
    with pytest.raises(FloatingPointError, match=r"global step 0 \(batch 0, pair index"):
        trainer.fit(module, SyntheticDataModule(lines_per_batch=2, batches_per_epoch=2))
    for k, v in module.metric.state_dict().items():
        torch.testing.assert_close(v, before[k], rtol=0, atol=0)


class _Losses(L.Callback):
    def __init__(self) -> None:
        self.values: list[float] = []

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        self.values.append(float(outputs["loss"]))


def _losses(cpu_trainer, seed: int) -> list[float]:
    L.seed_everything(seed)
    losses = _Losses()
    trainer = cpu_trainer(max_steps=4, callbacks=[losses], limit_val_batches=0)
    trainer.fit(SSDMModule(lr=1e-2), SyntheticDataModule(lines_per_batch=4, batches_per_epoch=4, seed=seed))
    return losses.values


def test_same_seed_same_losses(cpu_trainer):
    first, second = _losses(cpu_trainer, 0), _losses(cpu_trainer, 0)
    assert len(first) == 4
    assert first == second
    assert _losses(cpu_trainer, 1) != first
