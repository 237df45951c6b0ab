"""Piecewise shearing, the baseline of the seed paper's Fig. 5.

Every constrained sample ``i_j`` is displaced by ``D_j = target_j - p_{i_j}``;
the samples between two consecutive constrained samples get the
displacement interpolated linearly in the arc length of the reference, and
the samples before the first (after the last) constrained sample get that
sample's displacement unchanged. Straight pieces stay straight between
constrained samples, at the cost of a kink at each of them (Fig. 5).

``shear`` replaces the Laplacian solve rather than post-processing it: use
it as ``align,shear`` instead of ``align,laplace``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from laptraj.stages.base import EditState, Stage, check_problem


def shear(points, indices, targets) -> np.ndarray:
    """Displace a trajectory piecewise linearly in arc length (Fig. 5).

    Parameters
    ----------
    points : array-like, shape (n, d)
        The (aligned) reference trajectory, d >= 1.
    indices : array-like of int, shape (k,)
        Constrained samples, unique, ``0 <= i < n``, k >= 1 (any order).
    targets : array-like, shape (k, d)
        Target position of each constrained sample.

    Returns
    -------
    ndarray, shape (n, d)
        The sheared trajectory; constrained rows equal ``targets`` exactly.
        Between two constrained samples with no arc length between them
        (duplicate samples) the displacement is interpolated in the sample
        index instead.

    Raises
    ------
    InputError
        Bad shapes or non-finite values.
    ConstraintError
        No constraint, an index out of range, or duplicate indices.
    """
    points, indices, targets = check_problem(points, indices, targets, "shear", min_samples=1)
    order = np.argsort(indices)
    indices, targets = indices[order], targets[order]
    shifts = targets - points[indices]
    n, k = len(points), len(indices)
    arc = np.zeros(n)
    np.cumsum(np.sqrt(np.sum(np.diff(points, axis=0) ** 2, axis=1)), out=arc[1:])
    samples = np.arange(n)
    # Constrained samples at or before each sample; clipping holds the first
    # (last) displacement constant before (after) the constrained range.
    count = np.searchsorted(indices, samples, side="right")
    result = points + shifts[np.clip(count - 1, 0, k - 1)]
    inside = np.flatnonzero((samples > indices[0]) & (samples < indices[-1]))
    if inside.size:
        piece = count[inside] - 1  # between constrained samples piece and piece + 1
        lo, hi = indices[piece], indices[piece + 1]
        span = arc[hi] - arc[lo]
        weight = np.where(
            span > 0,
            (arc[inside] - arc[lo]) / np.where(span > 0, span, 1.0),
            (inside - lo) / (hi - lo),
        )
        result[inside] += weight[:, None] * (shifts[piece + 1] - shifts[piece])
    result[indices] = targets
    return result


def _run(state: EditState, params: Mapping[str, Any]) -> EditState:
    from laptraj.orientation import edit_stage_state

    if len(state.indices):
        points = shear(state.reference, state.indices, state.targets)
    else:  # orientation constraints only: positions keep the reference
        points = state.reference
    figures = {"largest_move": float(np.linalg.norm(points - state.reference, axis=1).max())}
    state = state.replace(points=points, figures=figures)
    if state.orientation is None:
        return state
    arc = np.zeros(len(points))
    np.cumsum(np.linalg.norm(np.diff(state.reference, axis=0), axis=1), out=arc[1:])
    # the orientation correction is interpolated by SLERP in arc length
    return edit_stage_state(state, param=arc)


STAGE = Stage(
    name="shear",
    run=_run,
    params=(),
    help="Piecewise shearing baseline (Fig. 5); replaces laplace: use align,shear. "
    "Orientation corrections are interpolated by SLERP in arc length.",
    edits_orientation=True,
    supports=frozenset({"position", "orientation", "hold"}),
)
