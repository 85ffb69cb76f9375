import numpy as np
import pytest
import torch
from conftest import random_band

from ssdm_lightning.strategies import ContrastiveDP, contrastive_dp_loss, get_strategy, max_mean_path, occluded_cells
from ssdm_lightning.strategies._common import StrategyArgumentError
from ssdm_lightning.strategies.contrastive_dp import foreground_edge_rows
from ssdm_lightning.strategies.dp import path_rows

NEG = float("-inf")


def tiny():
    # dense 3x3, D = 1: d0 diagonal 0.9, d1 cells (1,0) = 0.5, (2,1) = 0.8
    s = torch.tensor([[[0.9, NEG], [0.9, 0.5], [0.9, 0.8]]], dtype=torch.float64)
    path = torch.tensor([[[True, False], [True, False], [True, False]]])
    return s, path


def test_path_of_tiny_matrix():
    s, path = tiny()
    assert torch.equal(max_mean_path(s), path)


def test_hand_computed_loss():
    s, path = tiny()
    out = contrastive_dp_loss(s, path, margin=0.2, suppression_radius=0, occlusion_length=1)
    # rows: row 0 has nothing outside the path (no term), row 1: 0.2-0.9+0.5 < 0, row 2: 0.2-0.9+0.8 = 0.1
    # cols: col 0: 0.2-0.9+0.5 < 0, col 1: 0.2-0.9+0.8 = 0.1, col 2: nothing (no term); 3 kept cells
    assert float(out.diagnostics["loss_rows"]) == pytest.approx(0.1 / 3)
    assert float(out.diagnostics["loss_cols"]) == pytest.approx(0.1 / 3)
    assert float(out.loss) == pytest.approx(0.2 / 3)
    assert float(out.diagnostics["occluded_share"]) == 0.0
    assert torch.equal(out.diagnostics["kept"], path)


def test_radius_masks_everything_gives_zero_and_finite_grad():
    s, path = tiny()
    s = s.clone().requires_grad_(True)
    out = contrastive_dp_loss(s, path, suppression_radius=2)
    out.loss.backward()
    assert float(out.loss.detach()) == 0.0
    assert torch.isfinite(s.grad).all()


def test_occluded_cells_rule():
    # dense path (0,0) -down-> (1,0) -diag-> (2,1) -right-> (2,2) -diag-> (3,3); band cells (i, d)
    path = torch.zeros(1, 4, 3, dtype=torch.bool)
    for i, d in [(0, 0), (1, 1), (2, 1), (2, 0), (3, 0)]:
        path[0, i, d] = True
    occ = occluded_cells(path, 1)
    want = torch.zeros_like(path)
    for i, d in [(0, 0), (1, 1), (2, 1), (2, 0)]:  # column 0 holds 2 cells, row 2 holds 2 cells
        want[0, i, d] = True
    assert torch.equal(occ, want)
    assert not occluded_cells(path, 2).any()


def test_perfect_metric_gives_zero_loss():
    width, max_disp, true_d = 40, 8, 3
    s = torch.zeros(2, width, max_disp + 1, dtype=torch.float64)
    s[:, :, true_d] = 1.0
    s = s.masked_fill(torch.arange(width)[:, None] < torch.arange(max_disp + 1)[None], NEG)
    out = ContrastiveDP()(s)
    assert float(out.loss) == 0.0
    assert out.diagnostics["path"][:, true_d:, true_d].all()  # the path follows the true disparity
    assert float(out.diagnostics["occluded_share"]) == 0.0


def test_gradcheck_with_fixed_path():
    s = random_band(2, 7, 3, seed=5)
    path = max_mean_path(s)
    s = s.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: contrastive_dp_loss(x, path, margin=0.5, suppression_radius=1).loss, (s,))


def test_narrow_band_all_masked_is_finite():
    s = random_band(3, 3, 2, seed=1).requires_grad_(True)
    out = get_strategy("contrastive_dp", suppression_radius=2)(s)
    out.loss.backward()
    assert torch.isfinite(out.loss) and torch.isfinite(s.grad).all()


def test_out_of_range_arguments_are_refused_naming_the_argument():
    with pytest.raises(ValueError, match="margin"):
        ContrastiveDP(margin=-0.1)
    with pytest.raises(ValueError, match="suppression_radius"):
        ContrastiveDP(suppression_radius=-1)
    with pytest.raises(ValueError, match="occlusion_length"):
        ContrastiveDP(occlusion_length=0)
    with pytest.raises(ValueError, match="backend"):
        ContrastiveDP(backend="gpu")


def test_get_strategy_passes_hyper_parameters_and_refuses_others():
    s = get_strategy("contrastive_dp", margin=0.3, suppression_radius=1, occlusion_length=2, backend="torch")
    assert (s.margin, s.suppression_radius, s.occlusion_length, s.backend) == (0.3, 1, 2, "torch")
    # an argument of another strategy is an error naming the valid ones, never dropped without a word
    with pytest.raises(
        ValueError, match="positive_offset; valid: margin, suppression_radius, occlusion_length, backend"
    ):
        get_strategy("contrastive_dp", positive_offset=1.0)


@pytest.mark.parametrize("radius, jump", [(0, 2), (1, 1), (3, 2), (5, 4)])
def test_foreground_edge_rows_against_a_loop(radius, jump):
    rng = np.random.default_rng(radius * 10 + jump)
    d_min = rng.integers(-1, 9, size=(3, 30))
    d_min[1, :7] = -1  # rows before the path's start
    got = foreground_edge_rows(torch.from_numpy(d_min), radius, jump).numpy()
    want = np.zeros_like(got)
    for b in range(3):
        for i in range(30):
            near = [d_min[b, k] for k in range(max(0, i - radius), min(30, i + radius + 1)) if d_min[b, k] >= 0]
            want[b, i] = d_min[b, i] >= 0 and d_min[b, i] - min(near) >= jump
    assert np.array_equal(got, want)


def step_band(width=40, low=1, high=5, edge=20):
    """A line whose true disparity steps from ``low`` to ``high`` at dense row ``edge``: 1 there, 0 elsewhere."""
    s = torch.zeros(1, width, high + 2, dtype=torch.float64)
    i = torch.arange(width)
    s[0, i, torch.where(i < edge, low, high)] = 1.0
    return s.masked_fill(i[:, None] < torch.arange(high + 2)[None], NEG)


def test_edge_radius_drops_the_foreground_side_of_a_jump():
    s = step_band()
    path = max_mean_path(s)
    d_min = path_rows(path)[0][0].long()
    plain = contrastive_dp_loss(s, path).diagnostics["kept"]
    kept = contrastive_dp_loss(s, path, edge_radius=3, edge_jump=2).diagnostics["kept"]
    dropped = (plain & ~kept).any(dim=2)[0]
    # every dropped row is a kept foreground match (d = 5) with a disparity <= 3 on the path within 3 rows
    rows = torch.nonzero(dropped)[:, 0].tolist()
    assert rows and all(int(d_min[i]) == 5 for i in rows)
    for i in range(40):
        near = d_min[max(0, i - 3) : i + 4]
        expected = bool(plain[0, i].any()) and int(d_min[i]) - int(near[near >= 0].min()) >= 2
        assert bool(dropped[i]) == expected
    # the background side keeps its matches; a jump below edge_jump drops nothing
    assert not (plain & ~kept)[0, :20].any()
    assert torch.equal(contrastive_dp_loss(s, path, edge_radius=3, edge_jump=5).diagnostics["kept"], plain)


@pytest.mark.parametrize("kwargs", [{"edge_radius": -1}, {"edge_jump": 0}])
def test_bad_edge_arguments_are_refused(kwargs):
    with pytest.raises(StrategyArgumentError, match=next(iter(kwargs))):
        ContrastiveDP(**kwargs)


def test_edge_radius_is_deprecated_where_it_is_used_and_silent_where_off():
    import warnings

    from ssdm_lightning.strategies import ContrastiveDP

    with pytest.warns(FutureWarning, match="edge_radius is deprecated and will be removed in ssdm 0.2.0"):
        ContrastiveDP(edge_radius=5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a checkpoint's edge_radius 0 loads without a word
        ContrastiveDP(edge_radius=0, edge_jump=2)
