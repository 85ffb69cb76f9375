"""Helpers on banded similarities ``(B, W, D+1)``: input checks, column skewing, neighbourhood masks.

Dense coordinates: row i = reference pixel, column j = positive pixel, d = i - j; the band stores
``band[b, i, d] = dense[b, i, i - d]``. Column reductions use the *column band* ``(B, W, D+1)`` with
``col[b, j, d] = dense[b, j + d, j] = band[b, j + d, d]``, so nothing ever grows as W x W.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

NEG_INF = float("-inf")


def check_band(band: torch.Tensor, name: str = "sim_ref_pos") -> None:
    """Raise unless ``band`` is a floating ``(B, W, D+1)`` tensor with ``D < W``."""
    if not isinstance(band, torch.Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(band).__name__}")
    if band.dim() != 3:
        raise ValueError(f"{name}: expected a (B, W, D+1) band, got shape {tuple(band.shape)}")
    if not band.is_floating_point():
        raise TypeError(f"{name}: expected a floating tensor, got {band.dtype}")
    if band.shape[2] > band.shape[1] or band.shape[1] == 0 or band.shape[2] == 0:
        raise ValueError(f"{name}: expected 1 <= D+1 <= W, got shape {tuple(band.shape)}")


def check_same_shape(ref: torch.Tensor, other: torch.Tensor | None, name: str) -> torch.Tensor:
    """Raise unless ``other`` is given and has ``ref``'s shape; return it."""
    if other is None:
        raise ValueError(f"{name} is required by this strategy (needs_negatives=True)")
    check_band(other, name)
    if other.shape != ref.shape:
        raise ValueError(f"{name}: expected shape {tuple(ref.shape)}, got {tuple(other.shape)}")
    return other


def column_band(band: torch.Tensor, fill: float | bool = NEG_INF) -> torch.Tensor:
    """Skew a band to column-major order: ``(B, W, D+1)`` -> ``(B, W, D+1)``.

    ``col[b, j, d] = band[b, j + d, d]`` (dense cell (j + d, j)), ``fill`` where ``j + d >= W``.
    """
    batch, width, n_disp = band.shape
    j = torch.arange(width, device=band.device)[:, None]
    d = torch.arange(n_disp, device=band.device)[None, :]
    rows = j + d
    out = torch.gather(band, 1, rows.clamp(max=width - 1).expand(batch, width, n_disp))
    return out.masked_fill(rows >= width, fill)


def row_max(band: torch.Tensor) -> torch.Tensor:
    """Dense row maxima ``max_j S_ij``: ``(B, W, D+1)`` -> ``(B, W)`` indexed by i."""
    return band.amax(dim=2)


def column_max(band: torch.Tensor) -> torch.Tensor:
    """Dense column maxima ``max_i S_ij``: ``(B, W, D+1)`` -> ``(B, W)`` indexed by j."""
    return column_band(band).amax(dim=2)


def column_index(width: int, n_disp: int, device: torch.device) -> torch.Tensor:
    """Dense column ``j = i - d`` of every band cell: ``(W, D+1)`` (negative outside the image)."""
    i = torch.arange(width, device=device)[:, None]
    d = torch.arange(n_disp, device=device)[None, :]
    return i - d


def box_neighbourhood(mask: torch.Tensor, radius: int) -> torch.Tensor:
    """Dilate a band mask by a ``(2 r + 1)^2`` box in dense (i, j) coordinates.

    Cell (i', j') is set if some marked cell (i, j) has ``|i - i'| <= r`` and ``|j - j'| <= r``.

    Args:
        mask: bool ``(B, W, D+1)``.
        radius: r >= 0.

    Returns:
        bool ``(B, W, D+1)``.
    """
    if radius == 0:
        return mask.clone()
    batch, width, n_disp = mask.shape
    r = radius
    # Dilating along j (within a row) moves d; cells just outside the band (d in [-r, 0) or (D, D + r])
    # matter because the dilation along i (j fixed, i.e. (i + a, d + a)) brings them back into it.
    x = mask.to(torch.float32).reshape(batch * width, 1, n_disp)
    x = F.pad(x, (r, r))  # d in [-r, D + r]
    x = F.max_pool1d(x, kernel_size=2 * r + 1, stride=1, padding=r)  # row dilation, same length
    x = x.reshape(batch, width, n_disp + 2 * r)
    x = F.pad(x, (0, 0, r, r))  # i in [-r, W - 1 + r]
    out = torch.zeros(batch, width, n_disp, dtype=torch.bool, device=mask.device)
    for a in range(-r, r + 1):
        # M(i', d') |= R(i' + a, d' + a); R's padded index of d' + a is d' + a + r
        out |= x[:, r + a : r + a + width, r + a : r + a + n_disp] > 0
    return out & (column_index(width, n_disp, mask.device) >= 0)  # only cells inside the image
