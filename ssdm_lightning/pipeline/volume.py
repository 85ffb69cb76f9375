"""Similarity <-> cost volumes, the right view's volume, and the checks every step shares.

Volumes are ``(B, D+1, H, W)``. The zoo returns SIMILARITIES (higher = better, ``-inf`` where the match
falls outside the other image); the MC-CNN steps work on COSTS (lower = better, finite everywhere).
"""

from __future__ import annotations

import torch

__all__ = ["SIMILARITY_KINDS", "cost_from_similarity", "right_volume_from_left", "check_volume", "check_image"]

# How a similarity becomes MC-CNN's cost. "cosine01": the zoo's mccnn_fst similarity s = (cos + 1) / 2 in
# [0, 1]; MC-CNN's fst cost was -cos = 1 - 2 s, so 1 - 2 s keeps MC-CNN's units and its published pi1 / pi2
# apply unchanged. "negate": cost = -s, for any other similarity (e.g. hand-crafted costs returned as
# minus the cost); its P1 / P2 are then in that similarity's units.
SIMILARITY_KINDS: dict[str, tuple[float, float]] = {
    "cosine01": (1.0, -2.0),  # cost = 1 - 2 s
    "negate": (0.0, -1.0),  # cost = -s
}


def check_volume(volume: torch.Tensor, name: str = "volume") -> None:
    if not isinstance(volume, torch.Tensor) or volume.dim() != 4:
        shape = tuple(volume.shape) if isinstance(volume, torch.Tensor) else type(volume).__name__
        raise ValueError(f"{name}: expected a (B, D+1, H, W) tensor, got {shape}")


def check_image(image: torch.Tensor, volume: torch.Tensor, name: str) -> None:
    batch, _, height, width = volume.shape
    if not isinstance(image, torch.Tensor) or tuple(image.shape) != (batch, 1, height, width):
        shape = tuple(image.shape) if isinstance(image, torch.Tensor) else type(image).__name__
        raise ValueError(f"{name}: expected a ({batch}, 1, {height}, {width}) gray image, got {shape}")


def cost_from_similarity(similarity: torch.Tensor, kind: str = "cosine01") -> torch.Tensor:
    """Turn a similarity volume into a finite cost volume.

    Args:
        similarity: ``(B, D+1, H, W)``, higher = better; ``-inf`` or NaN where a disparity is impossible.
        kind: a key of :data:`SIMILARITY_KINDS`.

    Returns:
        ``(B, D+1, H, W)`` float32 cost, lower = better. Impossible cells get the largest finite cost of their
        image, so that they never win and stay finite through SGM (MC-CNN's NaN cells broke on newer Torch).
    """
    check_volume(similarity, "similarity")
    if kind not in SIMILARITY_KINDS:
        raise ValueError(f"unknown similarity kind {kind!r}; valid: {', '.join(sorted(SIMILARITY_KINDS))}")
    offset, scale = SIMILARITY_KINDS[kind]
    cost = offset + scale * similarity.float()
    finite = torch.isfinite(cost)
    worst = torch.where(finite, cost, torch.full_like(cost, float("-inf"))).flatten(1).amax(1)
    worst = torch.where(torch.isfinite(worst), worst, torch.zeros_like(worst))  # an all-invalid image
    return torch.where(finite, cost, worst.view(-1, 1, 1, 1).expand_as(cost))


def right_volume_from_left(left: torch.Tensor, fill: float = float("-inf")) -> torch.Tensor:
    """The right view's volume from the left one: ``right[b, d, y, x] = left[b, d, y, x + d]``.

    Right pixel ``x`` matches left pixel ``x + d`` (x_right = x_left - d), so no new similarity is computed.

    Args:
        left: ``(B, D+1, H, W)``.
        fill: value where ``x + d >= W`` (``-inf`` for similarities, a large cost for costs).

    Returns:
        ``(B, D+1, H, W)``.
    """
    check_volume(left, "left")
    _, ndisp, _, width = left.shape
    d = torch.arange(ndisp, device=left.device).view(1, ndisp, 1, 1)
    x = torch.arange(width, device=left.device).view(1, 1, 1, width)
    src = x + d
    index = src.clamp(max=width - 1).expand(left.shape[0], ndisp, left.shape[2], width)
    out = left.gather(3, index)
    return torch.where(src < width, out, torch.full_like(out, fill))
