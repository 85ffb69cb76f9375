from pathlib import Path

import lightning as L
import pytest
import torch
from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger

from ssdm_lightning.strategies import get_strategy, max_mean_path
from ssdm_lightning.training.callbacks import SimilarityMatrixLogger, similarity_image

WIDTH, DISP = 24, 5


class ToyModule(L.LightningModule):
    """A learnable band scored by a strategy, recording last_train_output like the real module."""

    def __init__(self, strategy: str):
        super().__init__()
        self.band = torch.nn.Parameter(torch.rand(2, WIDTH, DISP + 1, generator=torch.Generator().manual_seed(0)))
        self.strategy = get_strategy(strategy)
        self.last_train_output = None

    def training_step(self, batch, batch_idx):
        invalid = torch.arange(WIDTH)[:, None] < torch.arange(DISP + 1)[None]
        sim = self.band.masked_fill(invalid, float("-inf"))
        out = self.strategy(sim)
        self.last_train_output = {"sim_ref_pos": sim.detach(), "diagnostics": out.diagnostics}
        return out.loss

    def train_dataloader(self):
        return torch.utils.data.DataLoader(torch.zeros(4, 1), batch_size=1)

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.1)


def run(tmp_path, strategy, logger):
    trainer = L.Trainer(
        max_steps=3,
        logger=logger,
        callbacks=[SimilarityMatrixLogger(every_n_steps=1)],
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        accelerator="cpu",
        default_root_dir=tmp_path,
    )
    trainer.fit(ToyModule(strategy))
    return trainer


def read_events(path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(path), size_guidance={"images": 0, "scalars": 0})
    acc.Reload()
    return acc


@pytest.mark.parametrize("strategy", ["contrastive_dp", "contrastive"])
def test_logs_image_and_occluded_share(tmp_path, strategy):
    logger = TensorBoardLogger(tmp_path, name="tb")
    run(tmp_path, strategy, logger)
    acc = read_events(logger.log_dir)
    images = acc.Images("train/similarity")
    assert [e.step for e in images] == [1, 2, 3]
    assert (images[0].width, images[0].height) == (WIDTH, WIDTH)
    shares = [e.value for e in acc.Scalars("train/similarity_occluded_share")]
    assert len(shares) == 3 and all(0.0 <= v <= 1.0 for v in shares)


def test_without_tensorboard_training_runs_and_nothing_is_logged(tmp_path):
    logger = CSVLogger(tmp_path)
    trainer = run(tmp_path, "contrastive_dp", logger)
    assert trainer.global_step == 3
    logged = [p.read_text() for p in Path(logger.log_dir).glob("*.csv")]
    assert not any("similarity" in text for text in logged)


def test_image_colours():
    sim = torch.rand(1, 6, 3).masked_fill(torch.arange(6)[:, None] < torch.arange(3)[None], float("-inf"))
    path = max_mean_path(sim)[0]
    kept = path.clone()
    i, d = torch.nonzero(path)[0]
    kept[i, d] = False
    img = similarity_image(sim[0], path, kept)
    assert img.shape == (3, 6, 6)
    assert img[:, i, i - d].tolist() == pytest.approx([0.1, 0.4, 1.0])  # occluded: blue
    assert img[:, 0, 5].tolist() == [0.0, 0.0, 0.0]  # outside the band: black


def test_every_n_steps_below_1_is_refused():
    with pytest.raises(ValueError, match="every_n_steps"):
        SimilarityMatrixLogger(every_n_steps=0)


def test_fit_compares_a_network_with_baselines_of_its_own_patch():
    import zoo
    from ssdm_lightning.training.comparison import baseline_metric

    nine = zoo.get_model("mccnn_fst_skip", preset="middlebury", num_layers=4)  # a 9x9 network, Middlebury preset
    assert nine.receptive_field == 9
    for name in ("ad", "census"):
        assert baseline_metric(name, "middlebury", nine.receptive_field).receptive_field == 9
        assert baseline_metric(name, "middlebury", 11).receptive_field == 11  # the shipped networks: as before
        assert baseline_metric(name, "kitti", 9).receptive_field == 9
        assert baseline_metric(name, "kitti", 1).receptive_field == 9  # no usable patch: the preset's window
    # what fit's closing table calls it (WTAComparison labels each baseline by its window)
    ad = baseline_metric("ad", "middlebury", 9)
    assert f"ad {ad.receptive_field}x{ad.receptive_field}" == "ad 9x9"
