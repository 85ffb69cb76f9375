"""Compiled CPU kernels of the pipeline (numba, the optional ``ssdm[fast]`` extra).

The torch steps are vectorised along a scan line or over pixels, and on CPU they pay for every
elementwise pass over a volume of ``H * W * (D+1)`` cells: SGM makes about twenty per scan step. These
kernels make one pass per direction, the lanes of a scan in parallel over numba's threads; each view's costs
are converted from the similarity volume once (with the fill of impossible cells, and the right view read off
the left view's cells), into a buffer padded for the scans' vectors, which all four scans read.
The pipeline then costs less than the network's cost volume (KITTI, D = 228: 0.8x on 2 cores).

SGM, mismatch filling and the median give the same floats as the torch steps: the same float32 operations in
the same order (the only fast-math flag is "no NaN", true once impossible cells are filled; minima, exact in
any order, run on integer keys), which the tests check cell for cell. The bilateral filter sums its terms in
another order (about 1e-5 px apart).
"""

from __future__ import annotations

import functools
from types import SimpleNamespace
from typing import Any

from ssdm_lightning.system.accelerator import follow_torch_threads, numba_module

__all__ = ["numba_kernels", "ready_kernels"]


def ready_kernels() -> Any:
    """The compiled kernels, numba's thread count set to torch's (:func:`~ssdm_lightning.system.accelerator.follow_torch_threads`)."""
    follow_torch_threads()
    return numba_kernels()


@functools.lru_cache(maxsize=1)
def numba_kernels() -> Any:
    """The compiled kernels as a namespace (:mod:`.numba_sgm`'s scans, :mod:`.numba_filters`' filters,
    :mod:`.numba_wta`'s WTA maps), or None without numba. Those modules import numba, so they are
    imported here, on first use."""
    if numba_module() is None:  # optional accelerator
        return None
    from ssdm_lightning.pipeline import numba_filters, numba_sgm, numba_wta

    return SimpleNamespace(
        sgm_rows=numba_sgm.sgm_rows, sgm_columns=numba_sgm.sgm_columns, view_costs=numba_sgm.view_costs,
        largest_cost=numba_sgm.largest_cost, fill_worst=numba_sgm.fill_worst, direction_setup=numba_sgm.direction_setup,
        fill_mismatches=numba_filters.fill_mismatches, median_filter=numba_filters.median_filter,
        median_at=numba_filters.median_at,
        bilateral_filter=numba_filters.bilateral_filter, wta_maps=numba_wta.wta_maps,
        cost_ratios=numba_wta.cost_ratios,
    )  # fmt: skip
