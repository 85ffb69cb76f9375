"""The compiled (numba) pipeline kernels against the torch steps and the brute-force references."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from test_pipeline_steps import _sgm_reference, _synthetic  # the same folder (pytest puts it on sys.path)

from ssdm_lightning.pipeline import (
    MISMATCH,
    PipelineConfig,
    bilateral_filter,
    cost_from_similarity,
    fill_mismatches,
    median_filter,
    right_volume_from_left,
    run_pipeline,
    sgm,
)
from ssdm_lightning.pipeline.sgm import DIRECTIONS, aggregate_similarity, padded_disparities
from ssdm_lightning.system.accelerator import numba_available

pytestmark = pytest.mark.skipif(not numba_available(), reason="numba not installed (pip install 'ssdm[fast]')")

PARAMS = [
    (2.3, 18.38, 3.0, 2.0, 1.25, 0.08),  # kitti2015: P1 / alpha1 on one side of the vertical scans
    (4.0, 55.72, 3.0, 2.5, 1.0, 0.5),  # alpha1 = 1: two penalties
    (1.0, 4.0, 1.0, 1.0, 1.0, float("inf")),  # no edges at all
]


def _similarity(batch=2, ndisp=9, height=7, width=13, seed=0):
    """Zoo-like similarities: (B, D+1, H, W) disparity-innermost, -inf where x < d."""
    g = torch.Generator().manual_seed(seed)
    sim = torch.rand(batch, height, width, ndisp, generator=g).permute(0, 3, 1, 2)
    x = torch.arange(width).view(1, 1, 1, width)
    d = torch.arange(ndisp).view(1, ndisp, 1, 1)
    sim = torch.where(x >= d, sim, torch.full_like(sim, float("-inf")))
    images = torch.randn(2, batch, 1, height, width, generator=g)
    return sim, images[0], images[1]


@pytest.mark.parametrize("params", PARAMS)
@pytest.mark.parametrize("sign", [-1, 1, [-1, 1]])
def test_sgm_numba_gives_the_torch_floats(params, sign):
    sim, ref, oth = _similarity()
    cost = cost_from_similarity(sim)
    for directions in [DIRECTIONS, *[[r] for r in DIRECTIONS], DIRECTIONS[:2], DIRECTIONS[2:], DIRECTIONS[1:]]:
        expected = sgm(cost, ref, oth, *params, sign=sign, directions=directions, backend="torch")
        ours = sgm(cost, ref, oth, *params, sign=sign, directions=directions, backend="numba")
        assert torch.equal(ours, expected), directions


def test_sgm_numba_edge_classes_of_a_nan_pixel_and_an_edge_at_tau_are_torch_s():
    """The compiled set-up classes an edge as the torch one does where it is neither below nor above ``tau_so``: a
    NaN pixel's edges, and an edge of exactly ``tau_so``."""
    sim, ref, oth = _similarity()
    ref, oth = ref.clone(), oth.clone()
    ref[0, 0, 3, 4] = float("nan")
    oth[1, 0, 2, 7] = float("nan")
    ref[1, 0, 5, 5], ref[1, 0, 5, 6] = 0.25, 0.75  # |I(p) - I(p - r)| = tau_so (0.5), exactly
    cost = cost_from_similarity(sim)
    for sign in (-1, 1):
        expected = sgm(cost, ref, oth, *PARAMS[1], sign=sign, backend="torch")
        assert torch.equal(sgm(cost, ref, oth, *PARAMS[1], sign=sign, backend="numba"), expected)


@pytest.mark.parametrize("direction", DIRECTIONS)
@pytest.mark.parametrize("sign", [-1, 1])
def test_sgm_numba_matches_bruteforce(direction, sign):
    g = torch.Generator().manual_seed(0)
    cost = torch.rand(1, 5, 4, 7, generator=g)
    ref = torch.rand(1, 1, 4, 7, generator=g) * 0.3
    oth = torch.rand(1, 1, 4, 7, generator=g) * 0.3
    args = dict(pi1=0.3, pi2=1.1, q1=3.0, q2=2.0, alpha1=1.5, tau_so=0.1)
    ours = sgm(cost, ref, oth, sign=sign, directions=[direction], backend="numba", **args)[0].numpy()
    expected = _sgm_reference(cost[0].double().numpy(), ref[0, 0].double().numpy(), oth[0, 0].double().numpy(),
                              sign=sign, direction=direction, **args)  # fmt: skip
    np.testing.assert_allclose(ours, expected, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("right_view", [False, True])
@pytest.mark.parametrize("kind", ["cosine01", "negate"])
def test_sgm_of_a_similarity_volume_fuses_cost_and_right_view(right_view, kind):
    """The compiled path never builds the cost or the right volume; it must give their floats, NaN and
    all-invalid images included (impossible cells take the image's largest finite cost, 0 if none)."""
    sim, ref, oth = _similarity(batch=3)
    sim = sim.clone()
    sim[0, 2, 3, 5] = float("nan")
    sim[1] = float("-inf")  # no valid cell at all
    args = PARAMS[0]
    volume = right_volume_from_left(sim) if right_view else sim
    sign = 1 if right_view else -1
    expected = sgm(cost_from_similarity(volume, kind), ref, oth, *args, sign=sign, backend="torch")
    cost, disp = aggregate_similarity(sim, ref, oth, args, kind, sign, right_view, "numba")
    assert torch.equal(cost, expected)
    assert torch.equal(disp, expected.argmin(dim=1))  # the first minimum, as torch's argmin


def test_fill_mismatches_numba_gives_the_torch_values():
    g = torch.Generator().manual_seed(1)
    for trial in range(6):
        disp = torch.randint(0, 20, (2, 13, 17), generator=g).float() + torch.rand(2, 13, 17, generator=g)
        labels = torch.randint(0, 3, (2, 13, 17), generator=g, dtype=torch.uint8)
        if trial == 0:
            labels[0] = MISMATCH  # every ray leaves the image: the value stays
        expected = fill_mismatches(disp, labels, backend="torch")
        assert torch.equal(fill_mismatches(disp, labels, backend="numba"), expected)


@pytest.mark.parametrize("size", [1, 3, 5, 7])
def test_median_numba_gives_the_torch_values(size):
    g = torch.Generator().manual_seed(2)
    disp = torch.rand(2, 11, 14, generator=g) * 30
    disp[1, 4, 4] = float("inf")  # left out of the count, as torch's finite count does
    assert torch.equal(median_filter(disp, size, backend="numba"), median_filter(disp, size, backend="torch"))


@pytest.mark.parametrize("size", [3, 5, 7])
def test_median_of_the_finite_in_image_values_with_ties_and_non_finite_pixels(size):
    """OpenCV's sorting network takes the inner pixels of a 3x3 or 5x5 median, the kernel the border and the
    neighbours of NaN and +-inf (left out, a -inf too): both backends give the brute-force upper median."""
    g = torch.Generator().manual_seed(7)
    disp = torch.randint(0, 6, (2, 15, 19), generator=g).float()  # many ties
    disp[0, 7, 9], disp[0, 0, 3], disp[1, 5, 5], disp[1, 14, 18] = float("inf"), float("-inf"), float("nan"), 2.5
    disp[1, 9:12, 2:6] = float("nan")  # a window without one finite value: +inf
    numba_out = median_filter(disp, size, backend="numba")
    torch_out = median_filter(disp, size, backend="torch")
    r = size // 2
    for b in range(2):
        a = disp[b].numpy()
        for y in range(15):
            for x in range(19):
                win = a[max(0, y - r) : y + r + 1, max(0, x - r) : x + r + 1].ravel()
                win = np.sort(win[np.isfinite(win)])
                expected = win[len(win) // 2] if len(win) else np.inf
                assert numba_out[b, y, x].item() == expected and torch_out[b, y, x].item() == expected, (b, y, x)


@pytest.mark.parametrize("sigma, threshold", [(1.0, 2.0), (4.64, 5.0), (7.74, 5.0)])
def test_bilateral_numba_close_to_torch(sigma, threshold):
    g = torch.Generator().manual_seed(3)
    disp = (torch.rand(2, 23, 31, generator=g) * 30).round()
    ours = bilateral_filter(disp, sigma, threshold, backend="numba")
    # the same terms, summed in another order in float32
    torch.testing.assert_close(ours, bilateral_filter(disp, sigma, threshold, backend="torch"), rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("preset", ["kitti2012", "kitti2015", "middlebury"])
@pytest.mark.parametrize("given_right", [False, True])
def test_run_pipeline_backends_agree(preset, given_right):
    sim, left, right = _synthetic(h=14, w=30)
    sim = sim + 0.05 * torch.rand(sim.shape, generator=torch.Generator().manual_seed(7))
    cfg = PipelineConfig.preset(preset, similarity="negate", pi1=0.05, pi2=0.2, lr_check=True)
    sim_right = right_volume_from_left(sim) if given_right else None
    before_blur = dataclasses.replace(cfg, stop_after="median")
    exact = [
        run_pipeline(sim, sim_right, left, right, dataclasses.replace(before_blur, backend=b))
        for b in ("torch", "numba")
    ]
    assert torch.equal(exact[0], exact[1])
    full = [run_pipeline(sim, sim_right, left, right, dataclasses.replace(cfg, backend=b)) for b in ("torch", "numba")]
    torch.testing.assert_close(full[1], full[0], rtol=1e-5, atol=1e-4)
    assert (full[1][:, :, 8:] - 3).abs().max() < 0.5


def test_a_volume_of_another_layout_is_copied_once_and_gives_the_same_disparities(monkeypatch):
    from ssdm_lightning.pipeline.sgm import disparity_innermost

    sim, left, right = _similarity(batch=2, ndisp=9, height=14, width=30)
    sim = _zoo_layout(sim)
    assert disparity_innermost(sim) is sim  # nothing to copy
    copies = []
    real = np.ascontiguousarray

    def counting(array, *args, **kwargs):
        out = real(array, *args, **kwargs)
        copies.append(not np.shares_memory(out, array))
        return out

    monkeypatch.setattr(np, "ascontiguousarray", counting)  # what _numpy_cells copies with
    cfg = PipelineConfig.preset("middlebury", lr_check=True, backend="numba")
    expected = run_pipeline(sim, None, left, right, cfg)
    assert not any(copies)
    for other in (sim.contiguous(), sim.double(), sim.contiguous().double()):  # a user's volume, read from a file
        copies.clear()
        ready = disparity_innermost(other)
        assert ready.dtype == torch.float32 and ready[0].permute(1, 2, 0).is_contiguous() and torch.equal(ready, sim)
        copies.clear()
        assert torch.equal(run_pipeline(other, None, left, right, cfg), expected)
        assert not any(copies)  # the one copy is disparity_innermost's, shared by both views


def test_backend_is_checked():
    with pytest.raises(ValueError, match="auto, torch, numba"):
        PipelineConfig(backend="cuda")
    sim, ref, oth = _similarity(batch=1)
    with pytest.raises(ValueError, match="valid: auto, torch, numba"):
        sgm(cost_from_similarity(sim), ref, oth, 1.0, 2.0, backend="fast")


def test_workspace_reuses_its_buffers_and_changes_nothing():
    from ssdm_lightning.pipeline import PipelineWorkspace

    sim, left, right = _synthetic(h=14, w=30)
    cfg = PipelineConfig.preset("kitti2015", similarity="negate", pi1=0.05, pi2=0.2)
    workspace = PipelineWorkspace()
    plain = run_pipeline(sim, None, left, right, cfg)
    first = run_pipeline(sim, None, left, right, cfg, workspace)
    held = workspace.get("sums", (1, 14, 30, sim.shape[1]))
    costs = workspace.get("costs", (14, 30, padded_disparities(sim.shape[1])))  # each view's converted costs
    again = run_pipeline(sim, None, left, right, cfg, workspace)
    assert torch.equal(first, plain) and torch.equal(again, plain)
    assert workspace.get("sums", (1, 14, 30, sim.shape[1])) is held  # the same memory, call after call
    assert workspace.get("costs", (14, 30, padded_disparities(sim.shape[1]))) is costs
    assert workspace.get("sums", (1, 7, 30, sim.shape[1])) is not held  # another size: a new buffer
    workspace.clear()


def test_kernels_leave_torch_threads_as_they_were():
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        median_filter(torch.rand(1, 9, 9), 3, backend="numba")
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(threads)


def _awkward_similarity(seed: int, batch=2, ndisp=9, height=5, width=14) -> torch.Tensor:
    """Zoo-layout similarities with what a WTA can trip on: ties (values on a coarse grid), NaN, +-inf,
    -0.0 beside +0.0, and cells whose cost overflows float32."""
    g = torch.Generator().manual_seed(seed)
    sim = (torch.rand(batch, height, width, ndisp, generator=g) * 4).round() / 4  # ties everywhere
    pick = torch.rand(sim.shape, generator=g)
    sim = torch.where(pick < 0.05, torch.full_like(sim, float("nan")), sim)
    sim = torch.where((pick >= 0.05) & (pick < 0.08), torch.full_like(sim, float("inf")), sim)
    sim = torch.where((pick >= 0.08) & (pick < 0.11), torch.full_like(sim, -0.0), sim)
    sim = torch.where((pick >= 0.11) & (pick < 0.13), torch.full_like(sim, -3e38), sim)  # cost 1 + 6e38: inf
    sim = sim.permute(0, 3, 1, 2)
    x = torch.arange(width).view(1, 1, 1, width)
    d = torch.arange(ndisp).view(1, ndisp, 1, 1)
    sim = torch.where(x >= d, sim, torch.full_like(sim, float("-inf")))
    return _zoo_layout(sim)


def _zoo_layout(volume: torch.Tensor) -> torch.Tensor:
    """The same values, disparity innermost in memory (the zoo's volumes)."""
    return volume.permute(0, 2, 3, 1).contiguous().permute(0, 3, 1, 2)


@pytest.mark.parametrize("seed", range(4))
def test_wta_maps_numba_give_the_torch_values(seed):
    from ssdm_lightning.evaluation.metrics import right_wta_disparity, wta_disparity
    from ssdm_lightning.inference import cost_ratio

    sim = _awkward_similarity(seed)
    assert sim[0].permute(1, 2, 0).is_contiguous()  # the zoo's layout: "auto" takes the kernels
    left = wta_disparity(sim, backend="torch")
    assert torch.equal(wta_disparity(sim, backend="numba"), left)
    assert torch.equal(wta_disparity(sim), left)
    assert torch.equal(right_wta_disparity(sim, backend="numba"), right_wta_disparity(sim, backend="torch"))
    standard = sim.contiguous()  # (B, D+1, H, W) row-major: "numba" copies it, "auto" stays with torch
    assert torch.equal(right_wta_disparity(standard, backend="numba"), right_wta_disparity(sim, backend="torch"))
    g = torch.Generator().manual_seed(seed)
    # chosen disparities of every kind: the WTA, fractions (rounded half to even), out of range (clamped)
    for chosen in (left, torch.rand(left.shape, generator=g) * 12 - 2, torch.full_like(left, 2.5)):
        for kind in ("cosine01", "negate"):
            expected = cost_ratio(sim, chosen, kind, backend="torch")
            assert torch.equal(cost_ratio(sim, chosen, kind, backend="numba"), expected), kind


def test_compiled_wta_pass_gives_the_three_maps_of_the_torch_steps():
    from ssdm_lightning.evaluation.metrics import right_wta_disparity, wta_disparity
    from ssdm_lightning.inference import cost_ratio
    from ssdm_lightning.pipeline.wta import compiled_wta

    sim = _awkward_similarity(7, ndisp=17, width=30)
    left, right, ratio = compiled_wta(sim, with_right=True, kind="cosine01", backend="numba")
    assert torch.equal(left, wta_disparity(sim, backend="torch"))
    assert torch.equal(right, right_wta_disparity(sim, backend="torch"))
    assert torch.equal(ratio, cost_ratio(sim, left, "cosine01", backend="torch"))
    assert compiled_wta(sim, backend="torch") is None
    assert compiled_wta(sim.double()) is None  # "auto" never copies a volume: torch's row blocks instead


@pytest.mark.parametrize("dense", [True, False])
def test_predict_volume_mask_is_the_torch_steps_mask(dense):
    # without a pipeline the compiled pass gives the ratio at the WTA, not at the filled map: the same mask,
    # since the fills change only pixels the left-right check failed
    from ssdm_lightning.evaluation.metrics import right_wta_disparity, wta_disparity
    from ssdm_lightning.inference import PredictOptions, cost_ratio, predict_volume, validity_mask
    from ssdm_lightning.pipeline import fill_occlusions, lr_check

    sim, left_image, right_image = _similarity(ndisp=9, height=9, width=24, seed=3)
    sim = _zoo_layout(sim)
    options = PredictOptions(dense=dense)
    disp, mask = predict_volume(sim, left_image, right_image, None, options, "cosine01")
    wta = wta_disparity(sim, backend="torch")
    labels = lr_check(wta, right_wta_disparity(sim, backend="torch"), 9, 1.1)
    expected = fill_mismatches(fill_occlusions(wta, labels), labels, backend="torch") if dense else wta
    assert torch.equal(disp, expected)
    ratio = cost_ratio(sim, expected, "cosine01", backend="torch")
    assert torch.equal(mask, validity_mask(labels, ratio, options.confidence_threshold))
