"""Banded similarity between epipolar lines, the one interface every metric of the zoo shares.

Convention (x_right = x_left - d): for a reference line ``ref`` (left image) and a positive line ``pos``
(right image), the banded similarity is ``band[b, i, d] = S(ref_i, pos_{i-d})`` for d = 0..D, and
``-inf`` where ``i - d < 0``. Memory is ``W * (D + 1)``, never ``W * W``.

Precision: under ``torch.autocast`` in bf16 (Lightning's ``bf16-mixed``) the descriptors arrive in bf16
(the convolutions ran in bf16, accumulating in float32). Bands without autograd (inference, and the bands a
training step selects its cells on) are computed in float32 from them: the products and sums in float32,
each descriptor rounded to bf16 once. Bands with autograd (for strategies that do not select cells) run the
dot band's products in bf16 with float32 accumulation and round each entry to bf16 once. Every band is
returned in float32 (the ``l1`` / ``l2`` metrics compare in float32 throughout), and
:func:`pair_similarity`, which a training loss reads its cells with, computes in float32.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = [
    "band_similarity",
    "band_to_dense",
    "check_max_disparity",
    "band_dot_into",
    "band_block",
    "pair_similarity",
    "band_dtype",
    "BAND_METRICS",
    "REDUCED_DTYPES",
]


def check_max_disparity(max_disparity: int, width: int) -> None:
    """Raise ``ValueError`` unless ``0 <= max_disparity < width``."""
    if not isinstance(max_disparity, int) or isinstance(max_disparity, bool):
        raise TypeError(f"max_disparity must be an int, got {type(max_disparity).__name__}")
    if max_disparity < 0:
        raise ValueError(f"max_disparity must be >= 0, got {max_disparity}")
    if max_disparity >= width:
        raise ValueError(f"max_disparity must be < the line width {width}, got {max_disparity}")


def _pairwise(ref: torch.Tensor, pos: torch.Tensor, metric: str) -> torch.Tensor:
    """Similarity of aligned descriptors ``(..., F, n)`` x ``(..., F, n)`` -> ``(..., n)``."""
    if metric == "dot":
        return (ref * pos).sum(dim=-2)
    if metric == "l1":
        return -(ref - pos).abs().sum(dim=-2)
    if metric == "l2":
        # eps keeps the gradient finite where two descriptors coincide
        return -((ref - pos).pow(2).sum(dim=-2) + 1e-12).sqrt()
    raise ValueError(f"unknown band metric {metric!r}; valid: {sorted(BAND_METRICS)}")


BAND_METRICS = ("dot", "l1", "l2")
# autocast's reduced precisions: descriptors may come in these, similarities always leave in float32
REDUCED_DTYPES = (torch.float16, torch.bfloat16)


def band_dtype(descriptor_dtype: torch.dtype) -> torch.dtype:
    """The dtype of a band of descriptors in ``descriptor_dtype``: float32 for bf16 / float16, else the same."""
    return torch.float32 if descriptor_dtype in REDUCED_DTYPES else descriptor_dtype


def pair_similarity(
    ref: torch.Tensor, pos: torch.Tensor, metric: str = "dot", scale: float = 1.0, offset: float = 0.0
) -> torch.Tensor:
    """Similarity of aligned descriptor pairs ``(N, F)`` x ``(N, F)`` -> ``(N,)``, in float32 or wider.

    The cells of :func:`band_similarity` one by one: ``pair_similarity(ref[:, :, i].T, pos[:, :, i - d].T)``
    equals ``band[:, i, d]`` (to summation order). Reduced-precision descriptors are compared in float32.
    """
    if ref.shape != pos.shape or ref.dim() != 2:
        raise ValueError(
            f"expected two (N, F) descriptor sets of one shape, got {tuple(ref.shape)} and {tuple(pos.shape)}"
        )
    if metric not in BAND_METRICS:
        raise ValueError(f"unknown band metric {metric!r}; valid: {list(BAND_METRICS)}")
    if ref.dtype in REDUCED_DTYPES or pos.dtype in REDUCED_DTYPES:
        ref, pos = ref.float(), pos.float()
    value = _pairwise(ref.unsqueeze(-1), pos.unsqueeze(-1), metric)[:, 0]
    if metric == "dot" and (scale != 1.0 or offset):
        return value * scale + offset
    return value


def band_similarity(
    ref: torch.Tensor,
    pos: torch.Tensor,
    max_disparity: int,
    metric: str = "dot",
    block: int | None = None,
    *,
    scale: float = 1.0,
    offset: float = 0.0,
) -> torch.Tensor:
    """Banded similarity of descriptor lines.

    Args:
        ref: reference descriptors ``(B, F, W)`` (left image).
        pos: positive descriptors ``(B, F, W)`` (right image).
        max_disparity: D, with ``0 <= D < W``.
        metric: ``"dot"`` (dot product), ``"l1"`` (minus L1 distance) or ``"l2"`` (minus L2 distance).
        block: tile of pixels per matrix product (``"dot"`` only); None: 64 with autograd, else
            :func:`band_block`.
        scale, offset: ``"dot"`` only: return ``scale * dot + offset`` (fused; e.g. ``(cos + 1) / 2``).

    Returns:
        ``(B, W, D + 1)`` with ``[b, i, d] = S(ref[b, :, i], pos[b, :, i - d])`` and ``-inf`` where ``i < d``.

    Example:
        >>> r = torch.randn(2, 8, 16); band_similarity(r, r, 3).shape
        torch.Size([2, 16, 4])
    """
    if ref.dim() != 3 or pos.dim() != 3:
        raise ValueError(f"expected (B, F, W) descriptors, got {tuple(ref.shape)} and {tuple(pos.shape)}")
    if ref.shape != pos.shape:
        raise ValueError(f"reference and positive shapes differ: {tuple(ref.shape)} vs {tuple(pos.shape)}")
    if metric not in BAND_METRICS:
        raise ValueError(f"unknown band metric {metric!r}; valid: {list(BAND_METRICS)}")
    batch, _, width = ref.shape
    check_max_disparity(max_disparity, width)
    if metric == "dot":
        if torch.is_grad_enabled() and (ref.requires_grad or pos.requires_grad):
            band = _band_dot(ref * scale if scale != 1.0 else ref, pos, max_disparity, block or 64)
            band = band + offset if offset else band
            return band.float() if band.dtype in REDUCED_DTYPES else band
        out = ref.new_empty(batch, width, max_disparity + 1, dtype=band_dtype(ref.dtype))
        return band_dot_into(ref, pos, max_disparity, out, block=block, scale=scale, offset=offset)
    if scale != 1.0 or offset:
        raise ValueError(f"scale and offset apply to the 'dot' metric only, got metric {metric!r}")
    if ref.dtype in REDUCED_DTYPES or pos.dtype in REDUCED_DTYPES:
        # differences and sums of bf16 descriptors would round at every term: compare in float32
        ref, pos = ref.float(), pos.float()
    columns = []
    for d in range(max_disparity + 1):
        sim = _pairwise(ref[..., d:], pos[..., : width - d], metric)
        columns.append(F.pad(sim, (d, 0), value=float("-inf")))
    return torch.stack(columns, dim=-1)


def _band_dot(ref: torch.Tensor, pos: torch.Tensor, max_disparity: int, block: int) -> torch.Tensor:
    """Dot-product band by blocked matrix products.

    The line is cut into tiles of ``block`` reference pixels; each tile meets the ``block + D`` positive
    pixels it can match in one batched matrix product, and the band is read off the product's diagonals.
    That costs ``(1 + D / block)`` times the FLOPs of the band, at matrix-product speed.
    """
    batch, feats, width = ref.shape
    n_disp = max_disparity + 1
    n_tiles = -(-width // block)
    padded = n_tiles * block
    # ref tiles: (B, T, block, F)
    ref_t = F.pad(ref, (0, padded - width)).transpose(1, 2).reshape(batch, n_tiles, block, feats)
    # positive window for tile t covers pixels [t*block - D, t*block + block): pad D on the left
    pos_p = F.pad(pos, (max_disparity, padded - width)).transpose(1, 2)  # (B, D + padded, F)
    win = block + max_disparity
    pos_t = pos_p.unfold(1, win, block)  # (B, T, F, win)
    prod = torch.matmul(ref_t, pos_t)  # (B, T, block, win); [k, m] = ref(t*block+k) . pos(t*block+m-D)
    # band[k, d] = prod[k, k + D - d]: gather the diagonal band of each tile
    k = torch.arange(block, device=ref.device)
    d = torch.arange(n_disp, device=ref.device)
    cols = (k[:, None] + max_disparity - d[None, :]).expand(block, n_disp)
    band = torch.gather(prod, 3, cols.expand(batch, n_tiles, block, n_disp).contiguous())
    band = band.reshape(batch, padded, n_disp)[:, :width]
    i = torch.arange(width, device=ref.device)
    invalid = i[:, None] < d[None, :]
    return band.masked_fill(invalid, float("-inf"))


# rows of lines per batched product (CPU): the product buffer, rows x block x (block + D) floats, stays near
# the cache; on CUDA every line goes in one product (fewer launches)
_ROWS_PER_PRODUCT = 16


def band_block(max_disparity: int) -> int:
    """Reference pixels per tile of :func:`band_dot_into` for a range ``D``: the products cost ``(block + D) /
    (D + 1)`` times the band's FLOPs, and a small block multiplies slower. Measured on a KITTI pair (AMD EPYC,
    AVX2, float32, 96 maps, 2026-12-24): 48 at D 228 (1.2x the band's FLOPs), 32 at D 96 (1.3x)."""
    return 32 if max_disparity <= 128 else 48


def band_dot_into(
    ref: torch.Tensor,
    pos: torch.Tensor,
    max_disparity: int,
    out: torch.Tensor,
    block: int | None = None,
    scale: float = 1.0,
    offset: float = 0.0,
) -> torch.Tensor:
    """Dot-product band ``scale * (ref . pos) + offset`` written into ``out``, without autograd (inference).

    The lines are cut into tiles of ``block`` reference pixels. Tile ``t`` (pixels ``x0 .. x0 + block - 1``)
    meets the ``block + D`` positive pixels it can match, ``x0 - D .. x0 + block - 1``, in one matrix product,
    batched over lines. The positive lines are stored reversed (one copy of ``pos``, zero-padded), so that
    entry ``[k, d]`` of the band lies at column ``block - 1 - k + d`` of the product's row ``k``: the band is
    a strided view of the product with positive strides, read once into ``out`` (with the offset added, and
    ``-inf`` where ``x < d``, in the same pass). The products cost ``(block + D) / (D + 1)`` times the band's
    FLOPs, at the rate of a ``block x F x (block + D)`` matrix product; besides ``out``, only a group of
    lines (16 on CPU) is held at a time: its reversed copy of ``pos`` and one product buffer.

    Args:
        ref, pos: ``(B, F, W)`` descriptors (a channels-last ``(B, W, F)`` tensor transposed is cheapest).
        max_disparity: D, ``0 <= D < W`` (not checked here: see :func:`band_similarity`).
        out: ``(B, W, D+1)``, written and returned.
        block: tile size; None: :func:`band_block`.
        scale: multiplies the products (in the matrix product: a power of two gives the same bits as
            scaling after).
        offset: added to every finite entry.

    Returns:
        ``out``, with ``-inf`` where ``i < d``.
    """
    if out.shape != (ref.shape[0], ref.shape[2], max_disparity + 1):
        raise ValueError(f"out must be {(ref.shape[0], ref.shape[2], max_disparity + 1)}, got {tuple(out.shape)}")
    batch, feats, width = ref.shape
    n_disp = max_disparity + 1
    block = band_block(max_disparity) if block is None else block
    n_tiles = -(-width // block)
    front = n_tiles * block - width  # the reversed lines are padded in front to whole tiles
    win = block + max_disparity
    rows = batch if ref.device.type == "cuda" else min(batch, _ROWS_PER_PRODUCT)
    with torch.no_grad(), torch.autocast(ref.device.type, enabled=False):
        if ref.dtype in REDUCED_DTYPES or pos.dtype in REDUCED_DTYPES:
            # reduced-precision descriptors (autocast's convolutions) are compared in float32: one rounding
            # of each descriptor, none of the products or sums
            ref, pos = ref.to(out.dtype), pos.to(out.dtype)
        ref_w = ref.transpose(1, 2)  # (B, W, F)
        pos_w = pos.transpose(1, 2)
        # rev[r, front + j] = pos[r0 + r, W - 1 - j]; zeros stand for the pixels x < 0 (D of them, at the end)
        # and x >= W (front): rev[:, u * block : u * block + win] are the pixels tile T - 1 - u can match.
        # One group of lines at a time, so that it is reused from group to group (and stays below glibc's
        # mmap threshold: no fresh pages per call)
        rev = ref_w.new_zeros(rows, front + width + max_disparity, feats, dtype=out.dtype)
        buf = out.new_empty(rows, block, win)
        # [r, k, d] = buf[r, k, block - 1 - k + d]
        band = buf.as_strided((rows, block, n_disp), (block * win, win - 1, 1), buf.storage_offset() + block - 1)
        # added to the first tiles instead of the offset: -inf where x < d
        edge = min(max_disparity, width)
        x = torch.arange(edge, device=ref.device)[:, None]
        d = torch.arange(n_disp, device=ref.device)[None, :]
        left_edge = torch.full((edge, n_disp), float(offset), dtype=out.dtype, device=ref.device)
        left_edge.masked_fill_(x < d, float("-inf"))
        for r0 in range(0, batch, rows):
            r1 = min(batch, r0 + rows)
            n = r1 - r0
            rev[:n, front : front + width].copy_(pos_w[r0:r1].flip(1))
            for t in range(n_tiles):
                x0, u = t * block, n_tiles - 1 - t
                size = min(block, width - x0)
                product, source = buf[:n, :size], band[:n, :size]
                positive = rev[:n, u * block : u * block + win].transpose(1, 2)  # (n, F, win)
                torch.baddbmm(product, ref_w[r0:r1, x0 : x0 + size], positive, beta=0, alpha=scale, out=product)
                dest = out[r0:r1, x0 : x0 + size]
                if x0 < edge:
                    lim = min(size, edge - x0)
                    torch.add(source[:, :lim], left_edge[x0 : x0 + lim], out=dest[:, :lim])
                    if lim < size:
                        torch.add(source[:, lim:], offset, out=dest[:, lim:])
                elif offset:
                    torch.add(source, offset, out=dest)
                else:
                    dest.copy_(source)
    return out


def band_to_dense(band: torch.Tensor) -> torch.Tensor:
    """Expand a banded ``(B, W, D+1)`` similarity to the paper's dense ``(B, W, W)`` matrix.

    ``dense[b, i, j] = band[b, i, i - j]`` for ``0 <= i - j <= D`` and ``-inf`` elsewhere. For tests and
    plots only: memory grows as ``W * W``.
    """
    if band.dim() != 3:
        raise ValueError(f"expected a (B, W, D+1) band, got {tuple(band.shape)}")
    batch, width, n_disp = band.shape
    i = torch.arange(width, device=band.device)[:, None]
    j = torch.arange(width, device=band.device)[None, :]
    d = i - j
    inside = (d >= 0) & (d < n_disp)
    dense = torch.gather(band, 2, d.clamp(0, n_disp - 1).expand(batch, width, width))
    return dense.masked_fill(~inside, float("-inf"))
