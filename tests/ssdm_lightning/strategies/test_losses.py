import inspect

import pytest
import torch
from conftest import random_band

from ssdm_lightning.strategies import (
    STRATEGIES,
    Supervised,
    contrastive_loss,
    get_strategy,
    list_strategies,
    mil_loss,
    supervised_loss,
)

NEG = float("-inf")


def tiny_pos():
    return torch.tensor([[[0.1, NEG], [0.9, 0.3], [0.4, 0.8], [0.6, 0.7]]], dtype=torch.float64)


def const_like(s, value):
    return torch.full_like(s, value).masked_fill(~torch.isfinite(s), NEG)


def test_contrastive_hand_computed():
    out = contrastive_loss(tiny_pos(), margin=0.2, suppression_radius=0)
    # rows 1..3: only row 3 (0.7 vs 0.6) violates: 0.1; cols 0..2: only col 1 (0.9 vs 0.8): 0.1
    assert float(out.diagnostics["loss_rows"]) == pytest.approx(0.1 / 3)
    assert float(out.diagnostics["loss_cols"]) == pytest.approx(0.1 / 3)
    assert float(out.loss) == pytest.approx(0.2 / 3)
    # radius 1 leaves no second best in a 2-wide band: no term, loss 0
    assert float(contrastive_loss(tiny_pos(), suppression_radius=1).loss) == 0.0


def test_mil_hand_computed():
    s = tiny_pos()
    out = mil_loss(s, const_like(s, 0.6), const_like(s, 0.6), margin=0.2)
    # rows 1..3 maxima 0.9, 0.8, 0.7 vs 0.6 -> 0, 0, 0.1; cols 0..2 maxima 0.3, 0.9, 0.7 vs 0.6 -> 0.5, 0, 0.1
    assert float(out.diagnostics["loss_rows"]) == pytest.approx(0.1 / 3)
    assert float(out.diagnostics["loss_cols"]) == pytest.approx(0.6 / 3)


def test_mil_contrastive_is_the_sum_once():
    s = tiny_pos()
    neg = const_like(s, 0.6)
    out = get_strategy("mil_contrastive", suppression_radius=0)(s, neg, neg)
    assert float(out.loss) == pytest.approx(0.1 / 3 + 0.2 + 0.2 / 3)


def test_supervised_hand_computed():
    sim = random_band(1, 12, 7, seed=2)
    disparity = torch.zeros(1, 12, dtype=torch.float64)
    valid = torch.zeros(1, 12, dtype=torch.bool)
    disparity[0, 10] = disparity[0, 3] = 2.0
    valid[0, 10] = valid[0, 3] = True  # pixel 3's negative at d = 6 would leave the image: skipped
    offsets = torch.zeros(1, 12, 3, dtype=torch.float64)
    offsets[..., 0] = 0.75  # u_pos = +0.5
    offsets[..., 2] = 0.9  # positive sign, u_neg = negative_low = 4
    out = supervised_loss(sim, disparity, valid, offsets, margin=0.2)
    s = sim[0, 10]
    want = max(0.0, 0.2 + float(s[6]) - 0.5 * float(s[2] + s[3]))
    assert float(out.loss) == pytest.approx(want)
    assert float(out.diagnostics["samples"]) == 1


def test_supervised_seed_reproducible():
    sim = random_band(2, 30, 8, seed=4)
    disparity = torch.full((2, 30), 3.0, dtype=torch.float64)
    valid = torch.ones(2, 30, dtype=torch.bool)
    a = Supervised(seed=7)(sim, disparity=disparity, valid=valid).loss
    b = Supervised(seed=7)(sim, disparity=disparity, valid=valid).loss
    assert float(a) == float(b)
    with pytest.raises(ValueError, match="disparity"):
        Supervised()(sim)


def _gradcheck(fn, *inputs):
    inputs = tuple(x.requires_grad_(True) for x in inputs)
    assert torch.autograd.gradcheck(fn, inputs)


def test_gradcheck_contrastive():
    _gradcheck(lambda x: contrastive_loss(x, margin=0.5, suppression_radius=1).loss, random_band(2, 8, 3, seed=1))


def test_gradcheck_mil_and_mil_contrastive():
    s, n1, n2 = (random_band(2, 8, 3, seed=k) for k in (1, 2, 3))
    _gradcheck(lambda a, b, c: mil_loss(a, b, c, margin=0.5).loss, s, n1, n2)
    strat = get_strategy("mil_contrastive", margin=0.5, suppression_radius=1)
    _gradcheck(lambda a, b, c: strat(a, b, c).loss, s.detach(), n1.detach(), n2.detach())


def test_gradcheck_supervised():
    sim = random_band(2, 20, 9, seed=6)
    disparity = torch.full((2, 20), 4.0, dtype=torch.float64)
    valid = torch.ones(2, 20, dtype=torch.bool)
    offsets = torch.rand(2, 20, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    _gradcheck(lambda x: supervised_loss(x, disparity, valid, offsets, margin=1.0).loss, sim)


def perfect(batch=2, width=30, max_disp=8, true_d=3):
    s = torch.zeros(batch, width, max_disp + 1, dtype=torch.float64)
    s[:, :, true_d] = 1.0
    return s.masked_fill(torch.arange(width)[:, None] < torch.arange(max_disp + 1)[None], NEG)


def strategy_taking(name: str, **kwargs):
    """``get_strategy(name, ...)`` with those of ``kwargs`` that its class takes (get_strategy refuses others)."""
    accepted = inspect.signature(STRATEGIES[name].__init__).parameters
    return get_strategy(name, **{k: v for k, v in kwargs.items() if k in accepted})


@pytest.mark.parametrize("name", sorted(STRATEGIES))
def test_perfect_metric_gives_zero_loss(name):
    s = perfect()
    neg = const_like(s, 0.0)
    disparity = torch.full(s.shape[:2], 3.0, dtype=torch.float64)
    valid = torch.ones(s.shape[:2], dtype=torch.bool)
    out = strategy_taking(name, seed=0)(s, neg, neg, disparity=disparity, valid=valid)
    assert float(out.loss) == 0.0


@pytest.mark.parametrize("name", sorted(STRATEGIES))
def test_narrow_band_is_finite(name):
    s, n1, n2 = (random_band(2, 3, 2, seed=k).requires_grad_(True) for k in (1, 2, 3))
    disparity = torch.full((2, 3), 1.0, dtype=torch.float64)
    valid = torch.ones(2, 3, dtype=torch.bool)
    out = strategy_taking(name, suppression_radius=2)(s, n1, n2, disparity=disparity, valid=valid)
    out.loss.backward()
    assert torch.isfinite(out.loss)
    for x in (s, n1, n2):
        assert x.grad is None or torch.isfinite(x.grad).all()
    for value in out.diagnostics.values():
        if value.dim() == 0:
            assert torch.isfinite(value)


def test_registry_lists_the_names_and_refuses_an_unknown_one_listing_them():
    assert list_strategies() == ["contrastive", "contrastive_dp", "mil", "mil_contrastive", "supervised"]
    with pytest.raises(ValueError, match="contrastive_dp") as err:
        get_strategy("contrastive-dp")
    assert "mil_contrastive" in str(err.value)
    assert get_strategy("mil").needs_negatives and get_strategy("supervised").needs_ground_truth
    assert not get_strategy("contrastive_dp").needs_negatives


@pytest.mark.parametrize("name", sorted(STRATEGIES))
def test_hyper_parameters_are_kept_and_out_of_range_ones_refused(name):
    s = strategy_taking(name, margin=0.3, suppression_radius=1, occlusion_length=2)
    assert s.margin == 0.3
    with pytest.raises(ValueError, match="margin"):
        get_strategy(name, margin=-1.0)
    if hasattr(s, "suppression_radius"):
        assert s.suppression_radius == 1
        with pytest.raises(ValueError, match="suppression_radius"):
            get_strategy(name, suppression_radius=-1)


def test_missing_negatives_raise():
    s = random_band(1, 6, 2, seed=0)
    with pytest.raises(ValueError, match="sim_ref_neg"):
        get_strategy("mil")(s)
    with pytest.raises(ValueError, match="shape"):
        get_strategy("mil")(s, random_band(1, 6, 3, seed=0), s)
