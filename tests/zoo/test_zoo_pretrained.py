"""Shipped pretrained weights: each loads, carries a model card, and errors name what is wrong."""

from __future__ import annotations

import pytest
import torch

import zoo


@pytest.mark.parametrize("name", zoo.list_pretrained())
def test_pretrained_loads_with_card(name):
    model = zoo.pretrained(name)
    assert not model.training
    model_name, kwargs, _, _ = zoo.PRETRAINED[name]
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
    monkeypatch.setitem(zoo.PRETRAINED, "ghost", ("mccnn_fst", {"preset": "kitti"}, "ghost.pt", "ghost.md"))
    with pytest.raises(FileNotFoundError, match="ghost.pt"):
        zoo.pretrained("ghost")


def test_module_starts_from_pretrained():
    from ssdm_lightning.module import ConfigurationError, SSDMModule

    module = SSDMModule(pretrained="mccnn_fst_kitti")
    module.setup("test")
    for k, v in zoo.pretrained("mccnn_fst_kitti").state_dict().items():
        torch.testing.assert_close(module.metric.state_dict()[k], v)
    with pytest.raises(ConfigurationError, match="--model.preset middlebury"):
        SSDMModule(pretrained="mccnn_fst_mb")
    # an injected net of the same model whose settings hold no weights (a pooling radius) starts from them too
    pooled = SSDMModule(net=zoo.MCCNNFstSkip(preset="middlebury", pool_radius=2), preset="middlebury", pretrained="mccnn_fst_mb")
    pooled.setup("test")
    for k, v in zoo.pretrained("mccnn_fst_mb").state_dict().items():
        torch.testing.assert_close(pooled.metric.state_dict()[k], v)
    with pytest.raises(ConfigurationError, match="pretrained 'mccnn_fst_mb' is mccnn_fst_skip"):
        SSDMModule(net=zoo.MCCNNFstSkip(preset="middlebury", features=32), preset="middlebury", pretrained="mccnn_fst_mb")
