"""Shipped pretrained weights: each loads, carries a model card, and errors name what is wrong."""

from __future__ import annotations

import pytest
import torch

import zoo


@pytest.mark.parametrize("name", zoo.list_pretrained())
def test_pretrained_loads_with_card(name):
    model = zoo.pretrained(name)
    assert not model.training
    entry = zoo.PRETRAINED[name]
    model_name, kwargs = entry.model, entry.arguments
    fresh = zoo.get_model(model_name, **kwargs)
    assert model.state_dict().keys() == fresh.state_dict().keys()
    # trained weights, not a fresh initialisation
    assert any(not torch.equal(a, b) for a, b in zip(model.state_dict().values(), fresh.state_dict().values()))
    card = zoo.model_card(name)
    assert name in card and "WTA error" in card and "steps" in card


def test_unknown_name_lists_valid_ones():
    with pytest.raises(ValueError, match="mccnn_fst_kitti"):
        zoo.pretrained("nope")


def test_missing_file_is_named(monkeypatch):
    monkeypatch.setitem(
        zoo.PRETRAINED, "ghost", zoo.ShippedWeights("mccnn_fst", {"preset": "kitti"}, "ghost.pt", "ghost.md")
    )
    with pytest.raises(FileNotFoundError, match="ghost.pt"):
        zoo.pretrained("ghost")


def test_module_starts_from_pretrained():
    from ssdm_lightning.training.module import ConfigurationError, SSDMModule

    module = SSDMModule(pretrained="mccnn_fst_kitti_9x9")
    module.setup("test")
    for k, v in zoo.pretrained("mccnn_fst_kitti_9x9").state_dict().items():
        torch.testing.assert_close(module.metric.state_dict()[k], v)
    with pytest.raises(ConfigurationError, match="--model.preset middlebury"):
        SSDMModule(pretrained="mccnn_fst_mb")
    # mccnn_fst_kitti changed nets: a config of the plain fst is told the weights that fit it
    with pytest.raises(
        ConfigurationError, match=r"--model.preset middlebury \(shipped weights for mccnn_fst: mccnn_fst_kitti_9x9\)"
    ):
        SSDMModule(net="mccnn_fst", preset="kitti", pretrained="mccnn_fst_kitti")
    # an injected net of the same model whose settings hold no weights (a pooling radius) starts from them too
    pooled = SSDMModule(
        net=zoo.MCCNNFstSkip(preset="middlebury", pool_radius=2), preset="middlebury", pretrained="mccnn_fst_mb"
    )
    pooled.setup("test")
    for k, v in zoo.pretrained("mccnn_fst_mb").state_dict().items():
        torch.testing.assert_close(pooled.metric.state_dict()[k], v)
    with pytest.raises(ConfigurationError, match="pretrained 'mccnn_fst_mb' is mccnn_fst_skip"):
        SSDMModule(
            net=zoo.MCCNNFstSkip(preset="middlebury", features=32), preset="middlebury", pretrained="mccnn_fst_mb"
        )


def test_module_builds_the_guided_net_the_guided_weights_expect():
    # mccnn_fst_mb_guided is mccnn_fst_skip with guide_gamma 1.0 (no weights): by the model's name the module
    # builds it so, and its saved net restores it; an injected net keeps its own setting
    from ssdm_lightning.training.module import SSDMModule

    module = SSDMModule(net="mccnn_fst_skip", preset="middlebury", pretrained="mccnn_fst_mb_guided")
    module.setup("test")
    assert module.metric.tower.guide_gamma == 1.0
    assert zoo.build_metric(module.hparams["net"]).tower.guide_gamma == 1.0
    image = torch.randn(1, 1, 24, 40)
    with torch.no_grad():
        torch.testing.assert_close(module.metric.embed(image), zoo.pretrained("mccnn_fst_mb_guided").embed(image))
    plain = SSDMModule(net=zoo.MCCNNFstSkip(preset="middlebury"), preset="middlebury", pretrained="mccnn_fst_mb_guided")
    assert plain.metric.tower.guide_gamma == 0
    assert (
        SSDMModule(net="mccnn_fst_skip", preset="middlebury", pretrained="mccnn_fst_mb").metric.tower.guide_gamma == 0
    )


@pytest.mark.parametrize("name", ["mccnn_fst_mb_fast", "mccnn_fst_kitti_fast"])
def test_the_fast_tier_loads_by_its_name_into_its_narrow_network(name):
    # --model.pretrained NAME gives the net by the model's name: the module builds the 24-map tower the weights fit
    from ssdm_lightning.training.module import SSDMModule

    module = SSDMModule(net="mccnn_fst_skip", preset="middlebury", pretrained=name)
    module.setup("test")
    assert (module.metric.tower.features, module.metric.skip_features) == (24, 8)
    assert zoo.build_metric(module.hparams["net"]).tower.features == 24
    image = torch.randn(1, 1, 24, 40)
    with torch.no_grad():
        torch.testing.assert_close(module.metric.embed(image), zoo.pretrained(name).embed(image))


def _written(value: object) -> str:
    return str(value).lower() if isinstance(value, bool) else str(value)


def test_the_docs_and_readme_name_every_shipped_weight_and_its_settings():
    """docs/pipeline.md's table of settings per weight says what zoo.PRETRAINED holds (it once kept a re-shipped
    weight's old settings), and the README's weights table has a row for every shipped name."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    table = (root / "docs" / "pipeline.md").read_text()
    readme = (root / "README.md").read_text()
    for name, entry in zoo.PRETRAINED.items():
        assert f"| `{name}` |" in readme, f"README.md's weights table has no row for {name}"
        for preset, settings in entry.pipeline.items():
            rows = [line for line in table.splitlines() if line.startswith(f"| `{name}` | `{preset}` |")]
            assert len(rows) == 1, f"docs/pipeline.md: no row for {name} with {preset}"
            cells = rows[0].split("|")[3]
            written = {pair.strip(" `").split(": ")[0]: pair.strip(" `").split(": ")[1] for pair in cells.split(",")}
            assert written == {k: _written(v) for k, v in settings.items()}, f"docs/pipeline.md, {name}: {cells}"
