"""Brute-force references for the strategy tests (tiny inputs only)."""

from __future__ import annotations

import math

import torch


def all_paths(band: torch.Tensor) -> list[list[tuple[int, int]]]:
    """Every valid path of one line ``(W, D+1)`` as lists of band cells (i, d), avoiding -inf cells."""
    width, n_disp = band.shape
    finite = torch.isfinite(band).tolist()
    paths: list[list[tuple[int, int]]] = []

    def ok(i: int, j: int) -> bool:
        d = i - j
        return 0 <= i < width and j >= 0 and 0 <= d < n_disp and finite[i][d]

    def walk(i: int, j: int, acc: list[tuple[int, int]]) -> None:
        acc = acc + [(i, i - j)]
        if i == width - 1:
            paths.append(acc)
        for di, dj in ((0, 1), (1, 0), (1, 1)):
            if ok(i + di, j + dj):
                walk(i + di, j + dj, acc)

    for i in range(n_disp):
        if ok(i, 0):
            walk(i, 0, [])
    return paths


def best_mean(band: torch.Tensor) -> float:
    """Best path mean of one line, -inf without a path."""
    values = band.tolist()
    best = -math.inf
    for p in all_paths(band):
        best = max(best, sum(values[i][d] for i, d in p) / len(p))
    return best


def is_valid_path(mask: torch.Tensor, band: torch.Tensor) -> bool:
    """Whether the cells of ``mask`` (W, D+1) form one valid path of ``band`` (checked move by move)."""
    width = band.shape[0]
    cells = sorted((int(i), int(i) - int(d)) for i, d in torch.nonzero(mask).tolist())  # dense (i, j)
    if not cells or cells[0][1] != 0 or cells[-1][0] != width - 1:
        return False
    if not all(bool(torch.isfinite(band[i, i - j])) for i, j in cells):
        return False
    return all((b[0] - a[0], b[1] - a[1]) in {(0, 1), (1, 0), (1, 1)} for a, b in zip(cells, cells[1:]))
