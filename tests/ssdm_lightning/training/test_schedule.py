"""The learning-rate drop over the last part of a budget (``--model.lr_drop_at 0.8``): the rate each step
trains with, by steps and by time, across a resume, and its settings' checks."""

from __future__ import annotations

from types import SimpleNamespace

import lightning as L
import pytest
from lightning.pytorch.callbacks import Timer

from ssdm_lightning.cli.command import build_cli, expand_short_forms, main
from ssdm_lightning.training.module import ConfigurationError, SSDMModule
from ssdm_lightning.training.schedule import budget_fraction, scheduled_lr


class RateLog(L.Callback):
    """The learning rate of each optimizer step, by global step."""

    def __init__(self) -> None:
        self.rates: dict[int, float] = {}

    def on_before_optimizer_step(self, trainer, pl_module, optimizer) -> None:
        self.rates[trainer.global_step] = optimizer.param_groups[0]["lr"]


def _fit(quick: list[str], argv: list[str], ckpt_path: str | None = None) -> RateLog:
    log = RateLog()
    cli = build_cli(expand_short_forms([*quick, "--trainer.logger", "false", "--model.lr", "0.01", *argv]), run=False)
    cli.trainer.callbacks.append(log)
    cli.trainer.fit(cli.model, datamodule=cli.datamodule, ckpt_path=ckpt_path)
    return log


def test_rate_is_constant_then_lowered_once(tmp_path, monkeypatch, quick_args):
    monkeypatch.chdir(tmp_path)
    log = _fit(
        quick_args(), ["--trainer.max_steps", "10", "--model.lr_drop_at", "0.6", "--model.lr_drop_factor", "0.1"]
    )
    assert sorted(log.rates) == list(range(10))
    # step k trains after k of the 10 steps: the drop from the step that starts with 6 done
    assert [log.rates[k] for k in range(10)] == pytest.approx([0.01] * 6 + [0.001] * 4)


def test_without_a_drop_the_rate_stays(tmp_path, monkeypatch, quick_args):
    monkeypatch.chdir(tmp_path)
    log = _fit(quick_args(), ["--trainer.max_steps", "4"])
    assert list(log.rates.values()) == pytest.approx([0.01] * 4)


def test_a_resumed_run_takes_up_the_lowered_rate(tmp_path, monkeypatch, quick_args):
    monkeypatch.chdir(tmp_path)
    main(["fit", *quick_args(), "--model.lr", "0.01", "--trainer.max_steps", "7", "--model.lr_drop_at", "0.5"])
    (last,) = tmp_path.glob("runs/ssdm/version_0/checkpoints/last.ckpt")
    log = _fit(quick_args(), ["--trainer.max_steps", "10", "--model.lr_drop_at", "0.5"], ckpt_path=str(last))
    assert sorted(log.rates) == [7, 8, 9] and list(log.rates.values()) == pytest.approx([0.001] * 3)


class FixedTimer(Timer):
    def __init__(self, elapsed: float, remaining: float) -> None:
        super().__init__(duration="00:00:10:00")
        self.elapsed, self.remaining = elapsed, remaining

    def time_elapsed(self, stage="train") -> float:
        return self.elapsed

    def time_remaining(self, stage="train") -> float:
        return self.remaining


def test_the_budget_share_is_the_nearer_end_of_time_and_steps():
    trainer = lambda timer, step, max_steps: SimpleNamespace(  # noqa: E731
        callbacks=[timer] if timer else [], global_step=step, max_steps=max_steps
    )
    assert budget_fraction(trainer(FixedTimer(48.0, 12.0), 10, 1000)) == pytest.approx(0.8)  # time nearer
    assert budget_fraction(trainer(FixedTimer(6.0, 54.0), 900, 1000)) == pytest.approx(0.9)  # steps nearer
    assert budget_fraction(trainer(None, 5, -1)) is None  # an epoch budget is not read
    assert scheduled_lr(1.0, 0.79, 0.8, 0.1) == 1.0 and scheduled_lr(1.0, 0.8, 0.8, 0.1) == pytest.approx(0.1)
    assert scheduled_lr(1.0, None, 0.8, 0.1) == 1.0 and scheduled_lr(1.0, 0.99, None, 0.1) == 1.0


@pytest.mark.parametrize(
    "drop_at, factor, needle",
    [(0.0, 0.1, "lr_drop_at"), (1.0, 0.1, "lr_drop_at"), (0.5, 0.0, "lr_drop_factor"), (0.5, 2.0, "lr_drop_factor")],
)
def test_drop_settings_out_of_range_are_refused(drop_at, factor, needle):
    with pytest.raises(ConfigurationError, match=needle):
        SSDMModule(lr_drop_at=drop_at, lr_drop_factor=factor)
