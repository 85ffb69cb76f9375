"""Occlusion masks derived from a dense left-view ground truth, for datasets that ship none.

The paper's WTA error counts non-occluded pixels only. Middlebury's v2 and MiddEval3 ship a mask; the 2014
full-size scenes, the 2005/2006 scenes and scikit-image's Motorcycle do not, and there about one valid
pixel in ten (Motorcycle) is occluded: its match is hidden in the right view, no metric can find it, and
counting it adds the same constant to every method's error.
"""

from __future__ import annotations

import numpy as np

__all__ = ["occluded_from_disparity", "nonoccluded_from_disparity"]


def occluded_from_disparity(disparity: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Left-view pixels that the right view cannot see, from the left GT alone (x_right = x_left - d).

    Pixel ``(y, x)`` with disparity ``d`` is occluded when its match ``x - d`` lies left of the right image
    (``x - d < 0``), or when a valid pixel ``x' > x`` of the same row lands strictly left of it,
    ``x' - d(x') < x - d``: a nearer surface then covers the match (the ordering constraint fails). A tie
    counts as visible: on integer GT it is the half-covered pixel at a depth edge, and Middlebury's own masks
    keep it. Invalid pixels occlude nothing and are never marked. Checked against the masks Middlebury ships
    with tsukuba and venus: away from their 20-pixel unevaluated border, 94-100% of the pixels marked here
    are occluded there, and 80-84% of theirs are found (theirs also use the right view's GT); counting ties
    as occluded would find them all on tsukuba but mark a quarter of its pixels wrongly.

    Args:
        disparity: ``(H, W)`` float GT, any value where ``valid`` is False.
        valid: ``(H, W)`` bool, where the GT exists.

    Returns:
        ``(H, W)`` bool, True at valid occluded pixels.
    """
    if disparity.shape != valid.shape or disparity.ndim != 2:
        raise ValueError(f"disparity {disparity.shape} and valid {valid.shape} must be one (H, W) shape")
    valid = valid.astype(bool)
    height, width = disparity.shape
    match = np.arange(width, dtype=np.float64)[None, :] - disparity.astype(np.float64)  # (H, W) x - d
    landing = np.where(valid, match, np.inf)
    # leftmost landing of the pixels strictly right of x: a suffix minimum, shifted by one column
    suffix = np.minimum.accumulate(landing[:, ::-1], axis=1)[:, ::-1]
    right_of = np.concatenate([suffix[:, 1:], np.full((height, 1), np.inf)], axis=1)
    return valid & ((match < 0) | (right_of < match))


def nonoccluded_from_disparity(disparity: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``(H, W)`` bool ``nonocc`` mask of a GT without one: ``valid`` less :func:`occluded_from_disparity`."""
    return valid & ~occluded_from_disparity(disparity, valid)
