"""Laplacian smoothing, the baseline of the seed paper's Fig. 7 (eq 24).

Each iteration moves every sample that is neither an endpoint nor held to
the centroid of its neighbours, ``p~_i = (p_{i-1} + p_{i+1}) / 2``, computing
all new positions from the previous iterate (Jacobi style); on a closed path
(``closed: true``) neighbours are taken cyclically and no sample is an
endpoint. The paper shows
that even one iteration rounds off distinctive corners and drifts from the
Laplacian result globally; the stage exists to reproduce that comparison.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from laptraj._validate import check_points
from laptraj.errors import InputError
from laptraj.stages.base import EditState, Param, Stage, check_fixed


def smooth(points, fixed, iterations: int = 1, closed: bool = False) -> np.ndarray:
    """Laplacian smoothing (eq 24) with the endpoints and ``fixed`` samples held.

    Parameters
    ----------
    points : array-like, shape (n, d)
        The trajectory to smooth, d >= 1.
    fixed : array-like of int, shape (k,)
        Samples that keep their position (the constraints); the endpoints
        are always held.
    iterations : int
        Number of Jacobi iterations, >= 0 (0 returns a copy).
    closed : bool
        The path is a loop (n >= 3): sample 0 moves to the centroid of
        ``p_{n-1}`` and ``p_1``, sample n-1 to that of ``p_{n-2}`` and ``p_0``;
        only the ``fixed`` samples are held.

    Returns
    -------
    ndarray, shape (n, d)
        The smoothed trajectory. O(n d) per iteration.

    Raises
    ------
    InputError
        Bad shapes, non-finite values, a bad ``iterations``, or ``closed``
        with fewer than 3 samples.
    ConstraintError
        A fixed index out of range.
    """
    points = check_points(points, copy=True)
    if isinstance(iterations, bool) or not isinstance(iterations, (int, np.integer)):
        raise InputError(f"`iterations` must be a whole number, got {iterations!r}")
    if iterations < 0:
        raise InputError(f"`iterations` must be at least 0, got {iterations!r}")
    n = len(points)
    if closed and n < 3:
        raise InputError(f"a closed path (closed: true) needs at least 3 samples, got {n}")
    moving = np.ones(n, dtype=bool)
    moving[check_fixed(fixed, n)] = False
    if n < 3:
        return points
    if closed:
        rows = np.flatnonzero(moving)
        before, after = (rows - 1) % n, (rows + 1) % n
        for _ in range(int(iterations)):
            points[rows] = 0.5 * (points[before] + points[after])
        return points
    moving[0] = moving[-1] = False
    rows = np.flatnonzero(moving)
    for _ in range(int(iterations)):
        centroids = 0.5 * (points[rows - 1] + points[rows + 1])
        points[rows] = centroids
    return points


def _run(state: EditState, params: Mapping[str, Any]) -> EditState:
    start = np.array(state.points, dtype=float)
    start[state.indices] = state.targets
    points = smooth(start, state.indices, params["iterations"],
                    closed=state.system is not None and state.system.closed)
    figures = {"iterations": params["iterations"],
               "largest_move": float(np.linalg.norm(points - state.reference, axis=1).max())}
    return state.replace(points=points, figures=figures)


STAGE = Stage(
    name="smooth",
    run=_run,
    params=(
        Param("iterations", int, 1, "Laplacian smoothing iterations (eq 24), at most 100000",
              minimum=0, maximum=100_000, flag="--smooth-iterations"),
    ),
    help="Laplacian smoothing baseline (eq 24): constrained samples and endpoints held "
    "(a closed path has none: neighbours wrap); acts on positions (orientations stay as "
    "laplace made them).",
    supports=frozenset({"position", "orientation", "hold", "closed"}),
)
