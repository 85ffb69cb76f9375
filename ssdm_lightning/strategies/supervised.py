"""Supervised baseline (MC-CNN fst's hinge) on the same lines, for comparison: needs ground truth."""

from __future__ import annotations

import torch

from ._band import check_band
from ._common import StrategyArgumentError, check_margin, hinge_mean
from .base import Strategy, StrategyOutput
from .terms import HingeTerms, TermSet, mean_weights

__all__ = ["Supervised", "interpolate_band", "supervised_loss", "supervised_terms"]


def interpolate_band(sim: torch.Tensor, disp: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Read ``S(ref_i, pos_{i - d})`` at real disparities by linear interpolation between the two
    neighbouring d cells (differentiable in ``sim``).

    Args:
        sim: ``(B, W, D+1)``.
        disp: ``(B, W)`` real disparities, one per reference pixel i.

    Returns:
        values ``(B, W)`` (0 where invalid) and valid ``(B, W)``: ``0 <= d <= D``, ``i - ceil(d) >= 0``,
        both cells finite.
    """
    batch, width, n_disp = sim.shape
    d0 = disp.floor()
    w = disp - d0
    inside = (disp >= 0) & (disp <= n_disp - 1)
    i = torch.arange(width, device=sim.device)[None, :]
    inside &= i - disp.ceil() >= 0
    k0 = d0.clamp(0, n_disp - 1).long()
    k1 = (k0 + 1).clamp(max=n_disp - 1)
    s0 = sim.gather(2, k0[..., None]).squeeze(2)
    s1 = sim.gather(2, k1[..., None]).squeeze(2)
    valid = inside & torch.isfinite(s0) & (torch.isfinite(s1) | (w == 0))
    zero = torch.zeros((), dtype=sim.dtype, device=sim.device)
    # select before mixing so that -inf cells never meet a weight (0 * -inf = NaN)
    s0 = torch.where(valid, s0, zero)
    s1 = torch.where(valid & (w > 0), s1, zero)
    return (1 - w) * s0 + w * s1, valid


def supervised_loss(
    sim: torch.Tensor,
    disparity: torch.Tensor,
    valid: torch.Tensor,
    offsets: torch.Tensor,
    positive_offset: float = 1.0,
    negative_low: float = 4.0,
    negative_high: float = 10.0,
    margin: float = 0.2,
) -> StrategyOutput:
    """``max(0, mu + s_neg - s_pos)`` averaged over pixels with ground truth and both samples in the band.

    Positive at ``d_gt + u_pos``, ``u_pos ~ U(-positive_offset, positive_offset)``; negative at
    ``d_gt +- u_neg``, ``u_neg ~ U(negative_low, negative_high)``, random sign.

    Args:
        sim: S(r, +) ``(B, W, D+1)``.
        disparity: ``(B, W)`` ground truth of the reference line.
        valid: bool ``(B, W)``.
        offsets: uniform [0, 1) draws ``(B, W, 3)`` (positive offset, negative offset, sign).

    Returns:
        loss, diagnostics ``samples`` (number of pairs used, 0-dim).
    """
    check_band(sim)
    if disparity.shape != sim.shape[:2] or valid.shape != sim.shape[:2]:
        raise ValueError(
            f"disparity and valid: expected shape {tuple(sim.shape[:2])}, got {tuple(disparity.shape)} "
            f"and {tuple(valid.shape)}"
        )
    disparity = disparity.to(sim.dtype)
    u_pos = (2 * offsets[..., 0] - 1) * positive_offset
    u_neg = negative_low + offsets[..., 1] * (negative_high - negative_low)
    sign = torch.where(offsets[..., 2] < 0.5, -1.0, 1.0).to(sim.dtype)
    s_pos, ok_pos = interpolate_band(sim, disparity + u_pos.to(sim.dtype))
    s_neg, ok_neg = interpolate_band(sim, disparity + sign * u_neg.to(sim.dtype))
    ok = valid.bool() & torch.isfinite(disparity) & ok_pos & ok_neg
    loss = hinge_mean(margin, s_pos, s_neg, ok)
    return StrategyOutput(loss, {"samples": ok.sum().to(sim.dtype)})


def _interpolation_cells(sim: torch.Tensor, disp: torch.Tensor):
    """The two cells and weights :func:`interpolate_band` mixes, and where it is valid: ``k0``, ``k1``
    (int64 ``(B, W)``, ``k1`` clamped into the image where its weight is 0), ``w``, ``valid``."""
    batch, width, n_disp = sim.shape
    d0 = disp.floor()
    w = disp - d0
    i = torch.arange(width, device=sim.device)[None, :]
    inside = (disp >= 0) & (disp <= n_disp - 1) & (i - disp.ceil() >= 0)
    k0 = d0.clamp(0, n_disp - 1).long()
    k1 = (k0 + 1).clamp(max=n_disp - 1)
    s0 = sim.gather(2, k0[..., None]).squeeze(2)
    s1 = sim.gather(2, k1[..., None]).squeeze(2)
    valid = inside & torch.isfinite(s0) & (torch.isfinite(s1) | (w == 0))
    k1 = torch.where(w > 0, k1, k0)  # an unused second cell points at the first (inside the image)
    return k0, k1, w, valid


@torch.no_grad()
def supervised_terms(
    sim: torch.Tensor,
    disparity: torch.Tensor,
    valid: torch.Tensor,
    offsets: torch.Tensor,
    positive_offset: float = 1.0,
    negative_low: float = 4.0,
    negative_high: float = 10.0,
    margin: float = 0.2,
) -> HingeTerms:
    """The cells :func:`supervised_loss` reads (two per side: the interpolated disparities' neighbours)."""
    check_band(sim)
    disparity = disparity.to(sim.dtype)
    u_pos = (2 * offsets[..., 0] - 1) * positive_offset
    u_neg = negative_low + offsets[..., 1] * (negative_high - negative_low)
    sign = torch.where(offsets[..., 2] < 0.5, -1.0, 1.0).to(sim.dtype)
    p0, p1, pw, ok_pos = _interpolation_cells(sim, disparity + u_pos.to(sim.dtype))
    n0, n1, nw, ok_neg = _interpolation_cells(sim, disparity + sign * u_neg.to(sim.dtype))
    ok = valid.bool() & torch.isfinite(disparity) & ok_pos & ok_neg
    line, i = torch.nonzero(ok, as_tuple=True)
    cells = lambda a, b: torch.stack([a[line, i], b[line, i]], dim=1)  # noqa: E731
    coef = lambda w: torch.stack([1 - w[line, i], w[line, i]], dim=1)  # noqa: E731
    ii = torch.stack([i, i], dim=1)
    terms = TermSet(
        "loss_hinge",
        "ref_pos",
        "ref_pos",
        line,
        ii,
        cells(p0, p1),
        ii,
        cells(n0, n1),
        mean_weights(len(i), len(i), sim.device),
        margin,
        coef(pw),
        coef(nw),
    )
    return HingeTerms([terms], {"samples": ok.sum().to(sim.dtype)})


class Supervised(Strategy):
    """MC-CNN fst's supervised hinge on the lines' ground truth (``needs_ground_truth``).

    Args:
        positive_offset: half-width of the positive's uniform disparity offset (KITTI 1).
        negative_low, negative_high: range of the negative's offset magnitude (KITTI 4, 10).
        margin: mu >= 0.
        seed: seeds a dedicated ``torch.Generator`` (one per device); None uses the global RNG, so
            ``lightning.seed_everything`` governs it.
    """

    needs_ground_truth = True
    selects = True

    def __init__(
        self,
        positive_offset: float = 1.0,
        negative_low: float = 4.0,
        negative_high: float = 10.0,
        margin: float = 0.2,
        seed: int | None = None,
    ) -> None:
        super().__init__()
        if not positive_offset >= 0:
            raise StrategyArgumentError(f"positive_offset must be >= 0, got {positive_offset}")
        if not 0 <= negative_low <= negative_high:
            raise StrategyArgumentError(
                f"expected 0 <= negative_low <= negative_high, got {negative_low}, {negative_high}"
            )
        self.positive_offset = float(positive_offset)
        self.negative_low = float(negative_low)
        self.negative_high = float(negative_high)
        self.margin = check_margin(margin)
        self.seed = seed
        self._generators: dict[str, torch.Generator] = {}

    def _generator(self, device: torch.device) -> torch.Generator | None:
        if self.seed is None:
            return None
        key = str(device)
        if key not in self._generators:
            self._generators[key] = torch.Generator(device=device).manual_seed(self.seed)
        return self._generators[key]

    def _offsets(self, sim_ref_pos: torch.Tensor, disparity, valid) -> torch.Tensor:
        check_band(sim_ref_pos)
        if disparity is None or valid is None:
            raise ValueError("the supervised strategy needs disparity and valid (needs_ground_truth=True)")
        dev = sim_ref_pos.device
        return torch.rand(
            (*sim_ref_pos.shape[:2], 3), generator=self._generator(dev), device=dev, dtype=sim_ref_pos.dtype
        )

    def _arguments(self, sim_ref_pos, disparity, valid) -> tuple:
        """What :func:`supervised_loss` and :func:`supervised_terms` take, in their order."""
        offsets = self._offsets(sim_ref_pos, disparity, valid)
        dev = sim_ref_pos.device
        settings = (self.positive_offset, self.negative_low, self.negative_high, self.margin)
        return (sim_ref_pos, disparity.to(dev), valid.to(dev), offsets, *settings)

    def forward(self, sim_ref_pos, sim_ref_neg=None, sim_neg_pos=None, disparity=None, valid=None) -> StrategyOutput:
        return supervised_loss(*self._arguments(sim_ref_pos, disparity, valid))

    def select(self, sim_ref_pos, sim_ref_neg=None, sim_neg_pos=None, disparity=None, valid=None) -> HingeTerms:
        return supervised_terms(*self._arguments(sim_ref_pos, disparity, valid))
