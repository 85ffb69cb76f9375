"""Similarity <-> cost volumes, the right view's volume, and the checks every step shares.

Volumes are ``(B, D+1, H, W)``. The zoo returns SIMILARITIES (higher = better, ``-inf`` where the match
falls outside the other image); the MC-CNN steps work on COSTS (lower = better, finite everywhere).
"""

from __future__ import annotations

import torch

__all__ = [
    "SIMILARITY_KINDS",
    "PERFECT_COST",
    "cost_from_similarity",
    "right_volume_from_left",
    "check_volume",
    "check_image",
]

# How a similarity becomes MC-CNN's cost. "cosine01": the zoo's mccnn_fst similarity s = (cos + 1) / 2 in
# [0, 1]; MC-CNN's fst cost was -cos = 1 - 2 s, so 1 - 2 s keeps MC-CNN's units and its published pi1 / pi2
# apply unchanged. "negate": cost = -s, for any other similarity (e.g. hand-crafted costs returned as
# minus the cost); its P1 / P2 are then in that similarity's units.
SIMILARITY_KINDS: dict[str, tuple[float, float]] = {
    "cosine01": (1.0, -2.0),  # cost = 1 - 2 s
    "negate": (0.0, -1.0),  # cost = -s
}

# the cost (offset + scale * similarity) of a perfect match, per similarity kind: -1 for -cos; 0 for the
# negated costs of the zoo's other metrics (distances and counts)
PERFECT_COST: dict[str, float] = {"cosine01": -1.0, "negate": 0.0}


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
    # one new volume (the input's memory layout), filled in bands of rows that stay in cache: the affine
    # map and the masked max of a band are one pass over memory, the fill of impossible cells a second
    cost = torch.empty_like(similarity, dtype=torch.float32)
    worst = cost.new_full((cost.shape[0],), float("-inf"))
    band = 8
    for y0 in range(0, cost.shape[2], band):
        part = torch.mul(similarity[:, :, y0 : y0 + band].float(), scale, out=cost[:, :, y0 : y0 + band]).add_(offset)
        masked = torch.where(torch.isfinite(part), part, torch.full_like(part, float("-inf")))
        worst = torch.maximum(worst, masked.flatten(1).amax(1))
    worst = torch.where(torch.isfinite(worst), worst, torch.zeros_like(worst))  # an all-invalid image
    for b, w in enumerate(worst.tolist()):
        cost[b].nan_to_num_(nan=w, posinf=w, neginf=w)
    return cost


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
    batch, ndisp, height, width = left.shape
    out = torch.empty_like(left)  # keeps the input's memory layout (the zoo's is disparity-innermost)
    s_b, s_d, s_y, s_x = left.stride()
    main = max(width - ndisp + 1, 0)  # columns x < W - D: x + d stays inside the row for every d
    if main:
        # right[b, d, y, x] = left[b, d, y, x + d]: a strided view (stride of d grows by the stride of x)
        view = left.as_strided((batch, ndisp, height, main), (s_b, s_d + s_x, s_y, s_x), left.storage_offset())
        out[..., :main].copy_(view)
    if main < width:  # the last D columns, where x + d may leave the image: a gather of those only
        d = torch.arange(ndisp, device=left.device).view(1, ndisp, 1, 1)
        x = torch.arange(main, width, device=left.device).view(1, 1, 1, width - main)
        src = x + d
        index = src.clamp(max=width - 1).expand(batch, ndisp, height, width - main)
        tail = left.gather(3, index)
        out[..., main:] = torch.where(src < width, tail, torch.full_like(tail, fill))
    return out
