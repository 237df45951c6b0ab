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

from laptraj.errors import ConstraintError, InputError
from laptraj.stages.base import EditState, Stage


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
    points, indices, targets = _check(points, indices, targets)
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


def _check(points, indices, targets):
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[0] < 1 or points.shape[1] < 1:
        raise InputError(f"Expected `points` with shape (n, d), got shape {points.shape}")
    if not np.all(np.isfinite(points)):
        raise InputError("`points` contains non-finite values")
    n, d = points.shape
    indices = np.asarray(indices).ravel()
    if indices.size == 0:
        raise ConstraintError("shear needs at least one constraint, got none")
    if not np.issubdtype(indices.dtype, np.integer):
        raise InputError(f"constraint indices must be integers, got dtype {indices.dtype}")
    indices = indices.astype(np.intp)
    bad = indices[(indices < 0) | (indices >= n)]
    if bad.size:
        raise ConstraintError(f"constraint index {int(bad[0])} is out of range for {n} samples")
    if len(np.unique(indices)) != len(indices):
        raise ConstraintError("constraint indices must be unique")
    targets = np.asarray(targets, dtype=float)
    if targets.shape != (len(indices), d):
        raise InputError(
            f"Expected targets with shape ({len(indices)}, {d}), got shape {targets.shape}"
        )
    if not np.all(np.isfinite(targets)):
        raise InputError("targets contain non-finite values")
    return points, indices, targets


def _run(state: EditState, params: Mapping[str, Any]) -> EditState:
    return state.replace(points=shear(state.reference, state.indices, state.targets))


STAGE = Stage(
    name="shear",
    run=_run,
    params=(),
    help="Piecewise shearing baseline (Fig. 5); replaces laplace: use align,shear.",
)
