"""Laplacian trajectory editing (seed paper sections III and IV-B, eqs 1-3, 13-15).

The edited trajectory ``P'`` minimises ``||L P' - Delta||^2`` with
``Delta = L P`` the differential coordinates of the (aligned) reference ``P``,
subject to positional constraints that are either met exactly (hard) or
added as weighted rows ``omega * w_c * (p'_c - c)`` (soft, eq 14).

The solve works on the displacement ``D = P' - P``, which minimises
``||L D||^2`` and is small compared with the coordinates. It never forms the
normal equations, whose condition number grows like ``n^4``: instead the
scaled augmented system (Bjorck)::

    [ alpha*I   A ] [s]   [b]
    [ A^T       0 ] [x] = [0]

is ordered sample by sample, which makes it banded (bandwidth 3, or 4 with
soft rows), and factorized once by LAPACK's banded LU with partial pivoting
for all ``d`` coordinates at once: O(n) time and memory, with an error of
the order of ``eps * cond(A)`` instead of ``eps * cond(A)^2``. One step of
iterative refinement with the same factors follows. ``alpha`` is set near
the smallest singular value of ``A``, which keeps the augmented matrix as
well conditioned as ``A`` itself.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy.linalg import lapack

from laptraj.errors import ConstraintError, InputError, SolverError
from laptraj.stages.base import EditState, Param, Stage

WEIGHTS = ("uniform", "scale")
ENDS = ("keep", "free")

#: Segments shorter than this fraction of the path length count as this long
#: when computing scale-dependent weights 1/l (duplicate samples have l = 0).
MIN_SEGMENT_FRACTION = 1e-9


def laplacian_coefficients(
    points: np.ndarray, weights: str = "uniform"
) -> tuple[np.ndarray, np.ndarray]:
    """Off-diagonal coefficients of the path Laplacian (eq 3).

    Row ``i`` of ``L`` is ``p_i - a_i p_{i-1} - b_i p_{i+1}``, with
    ``a_i + b_i = 1`` for interior samples. The endpoint rows have a single
    neighbour: ``a_0 = 0, b_0 = 1`` and ``a_{n-1} = 1, b_{n-1} = 0``.

    Parameters
    ----------
    points : ndarray, shape (n, d)
        The reference trajectory (only used for ``weights="scale"``).
    weights : {"uniform", "scale"}
        Uniform umbrella weights ``w_ij = 1`` or scale-dependent weights
        ``w_ij = 1 / l_ij``.

    Returns
    -------
    a, b : ndarray, shape (n,)
        Weight of the previous and of the next sample in each row.
    """
    n = len(points)
    if weights not in WEIGHTS:
        raise InputError(f"`weights` must be one of {', '.join(WEIGHTS)}, got {weights!r}")
    a = np.full(n, 0.5)
    if weights == "scale" and n > 2:
        lengths = np.linalg.norm(np.diff(points, axis=0), axis=1)
        total = lengths.sum()
        if total > 0:
            lengths = np.maximum(lengths, MIN_SEGMENT_FRACTION * total)
            # w_prev / (w_prev + w_next) with w = 1/l is l_next / (l_prev + l_next).
            a[1:-1] = lengths[1:] / (lengths[:-1] + lengths[1:])
    a[0], a[-1] = 0.0, 1.0
    return a, 1.0 - a


def laplacian_matrix(points: np.ndarray, weights: str = "uniform"):
    """The path Laplacian ``L`` (eq 3) as a sparse ``(n, n)`` CSR matrix."""
    import scipy.sparse as sp

    a, b = laplacian_coefficients(points, weights)
    n = len(points)
    return sp.diags([-a[1:], np.ones(n), -b[:-1]], [-1, 0, 1], format="csr")


def differential_coordinates(points: np.ndarray, weights: str = "uniform") -> np.ndarray:
    """Differential coordinates ``Delta = L P`` (eq 2), shape ``(n, d)``."""
    points = np.asarray(points, dtype=float)
    a, b = laplacian_coefficients(points, weights)
    delta = points.copy()
    delta[1:] -= a[1:, None] * points[:-1]
    delta[:-1] -= b[:-1, None] * points[1:]
    return delta


def laplace(
    points,
    indices,
    targets,
    *,
    hard: bool = True,
    omega: float = 1.0,
    weights: str = "uniform",
    ends: str = "keep",
    constraint_weights=None,
) -> np.ndarray:
    """Move constrained samples to targets, keeping differential coordinates.

    Solves eq 14 in the least-squares sense: the rows ``L P' = Delta`` of the
    reference's differential coordinates, plus the positional constraints.

    Parameters
    ----------
    points : array-like, shape (n, d)
        The (aligned) reference trajectory ``P``, n >= 2, any d >= 1.
    indices : array-like of int, shape (k,)
        Constrained sample indices (unique, ``0 <= i < n``), k >= 1.
    targets : array-like, shape (k, d)
        Target position of each constrained sample.
    hard : bool
        Meet the constraints exactly (default). ``False`` adds them as soft
        rows weighted by ``omega`` (eq 14).
    omega : float
        Weight of soft constraints relative to the Laplacian rows (> 0).
    weights : {"uniform", "scale"}
        Umbrella weights of eq 1: uniform ``1`` or scale-dependent ``1/l_ij``.
    ends : {"keep", "free"}
        Keep the two endpoint rows of eq 3 (default), or drop them as the
        paper author's demo code does; ``"free"`` needs k >= 2.
    constraint_weights : array-like, shape (k,), optional
        Per-constraint weights multiplying ``omega`` in soft mode.

    Returns
    -------
    ndarray, shape (n, d)
        The edited trajectory ``P'``. With hard constraints the constrained
        rows equal ``targets`` exactly.

    Raises
    ------
    InputError
        Shapes that do not match, non-finite values, bad options.
    ConstraintError
        No constraint, an index out of range, duplicate indices, or too few
        constraints to fix the solution.
    """
    points, indices, targets = _check_problem(points, indices, targets)
    n = len(points)
    if ends not in ENDS:
        raise InputError(f"`ends` must be one of {', '.join(ENDS)}, got {ends!r}")
    if ends == "free" and len(indices) < 2 and n > 2:
        raise ConstraintError(
            "laplace with ends 'free' needs at least 2 constraints "
            f"(got {len(indices)}): one leaves the slope of the trajectory undetermined"
        )
    if not hard and not (np.isfinite(omega) and omega > 0):
        raise InputError(f"`omega` must be a positive finite number, got {omega!r}")
    if constraint_weights is None:
        constraint_weights = np.ones(len(indices))
    constraint_weights = np.asarray(constraint_weights, dtype=float).ravel()
    if constraint_weights.shape != indices.shape:
        raise InputError(
            f"Expected {len(indices)} constraint weights, got {constraint_weights.size}"
        )
    positive = np.all(np.isfinite(constraint_weights)) and np.all(constraint_weights > 0)
    if not hard and not positive:
        raise InputError("constraint weights must be positive finite numbers")

    order = np.argsort(indices)
    indices, targets, constraint_weights = indices[order], targets[order], constraint_weights[order]
    shifts = targets - points[indices]
    a, b = laplacian_coefficients(points, weights)
    if hard:
        displacement = _solve_hard(a, b, indices, shifts, ends)
    else:
        displacement = _solve_soft(a, b, indices, shifts, omega * constraint_weights, ends)
    result = points + displacement
    if hard:
        result[indices] = targets
    if not np.all(np.isfinite(result)):
        raise SolverError("the Laplacian solve produced non-finite values")
    return result


def _check_problem(points, indices, targets):
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[0] < 2 or points.shape[1] < 1:
        raise InputError(f"Expected points with shape (n, d), n >= 2, got shape {points.shape}")
    if not np.all(np.isfinite(points)):
        raise InputError("points contain non-finite values")
    n, d = points.shape
    indices = np.asarray(indices).ravel()
    if indices.size == 0:
        raise ConstraintError("laplace needs at least one constraint, got none")
    if not np.issubdtype(indices.dtype, np.integer):
        raise InputError(f"constraint indices must be integers, got dtype {indices.dtype}")
    indices = indices.astype(np.intp)
    if indices.min() < 0 or indices.max() >= n:
        bad = indices[(indices < 0) | (indices >= n)][0]
        raise ConstraintError(f"constraint index {bad} is out of range for {n} samples")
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


def _row_mask(n: int, ends: str) -> np.ndarray:
    rows = np.ones(n, dtype=bool)
    if ends == "free" and n > 2:
        rows[0] = rows[-1] = False
    return rows


def _alpha(n: int, indices: np.ndarray, ends: str) -> float:
    """Estimate of the smallest singular value of the constrained Laplacian.

    A stretch of g samples between two anchors behaves like a discrete
    second derivative with fixed ends, smallest singular value ~ pi^2/(2 g^2);
    a stretch ending in a free end counts twice as long.
    """
    gaps = np.diff(indices).astype(float)
    ends_gap = [2.0 * indices[0] + 1.0, 2.0 * (n - 1 - indices[-1]) + 1.0]
    g = max(np.max(gaps, initial=1.0), *ends_gap, 1.0)
    return min(1.0, 0.5 * np.pi**2 / g**2)


def _solve_hard(a, b, indices, shifts, ends):
    n, d = len(a), shifts.shape[1]
    fixed = np.zeros(n, dtype=bool)
    fixed[indices] = True
    if fixed.all():
        return shifts.copy()
    rows = _row_mask(n, ends)
    alpha = _alpha(n, indices, ends)
    # Unknowns, sample by sample: s_j (scaled residual of row j) at 2j, x_j at 2j + 1.
    N = 2 * n
    sr = 2 * np.arange(n)
    sx = sr + 1
    entries = []
    # Row equations: alpha s_i + x_i - a_i x_{i-1} - b_i x_{i+1} = 0 (or s_i = 0 if dropped).
    entries.append((sr, sr, np.where(rows, alpha, 1.0)))
    ri = np.flatnonzero(rows)
    entries.append((sr[ri], sx[ri], np.ones(ri.size)))
    lo = ri[ri > 0]
    entries.append((sr[lo], sx[lo - 1], -a[lo]))
    hi = ri[ri < n - 1]
    entries.append((sr[hi], sx[hi + 1], -b[hi]))
    # Column equations: sum_i L_ij s_i = 0 for free j; x_j = shift for fixed j.
    free = np.flatnonzero(~fixed)
    diag = free[rows[free]]
    entries.append((sx[diag], sr[diag], np.ones(diag.size)))
    up = free[(free > 0)]
    up = up[rows[up - 1]]
    entries.append((sx[up], sr[up - 1], -b[up - 1]))
    dn = free[(free < n - 1)]
    dn = dn[rows[dn + 1]]
    entries.append((sx[dn], sr[dn + 1], -a[dn + 1]))
    entries.append((sx[indices], sx[indices], np.ones(len(indices))))
    rhs = np.zeros((N, d))
    rhs[sx[indices]] = shifts
    solution = _banded_solve(N, entries, rhs)
    return solution[sx]


def _solve_soft(a, b, indices, shifts, penalties, ends):
    n, d = len(a), shifts.shape[1]
    rows = _row_mask(n, ends)
    alpha = min(_alpha(n, indices, ends), float(np.min(penalties)))
    soft = np.zeros(n, dtype=np.intp)
    soft[indices] = 1
    # Unknowns, sample by sample: s_j, x_j and, at constrained samples, q_j.
    starts = np.concatenate(([0], np.cumsum(2 + soft)[:-1]))
    N = int(2 * n + len(indices))
    sr, sx = starts, starts + 1
    sq = sx[indices] + 1
    entries = [(sr, sr, np.where(rows, alpha, 1.0))]
    ri = np.flatnonzero(rows)
    entries.append((sr[ri], sx[ri], np.ones(ri.size)))
    lo = ri[ri > 0]
    entries.append((sr[lo], sx[lo - 1], -a[lo]))
    hi = ri[ri < n - 1]
    entries.append((sr[hi], sx[hi + 1], -b[hi]))
    cols = np.arange(n)
    entries.append((sx[cols[rows]], sr[cols[rows]], np.ones(np.count_nonzero(rows))))
    up = cols[1:][rows[:-1]]
    entries.append((sx[up], sr[up - 1], -b[up - 1]))
    dn = cols[:-1][rows[1:]]
    entries.append((sx[dn], sr[dn + 1], -a[dn + 1]))
    # Soft rows: alpha q_c + w_c x_c = w_c shift_c, and w_c q_c in column c.
    entries.append((sq, sq, np.full(len(indices), alpha)))
    entries.append((sq, sx[indices], penalties))
    entries.append((sx[indices], sq, penalties))
    rhs = np.zeros((N, d))
    rhs[sq] = penalties[:, None] * shifts
    solution = _banded_solve(N, entries, rhs)
    return solution[sx]


def _banded_solve(N, entries, rhs):
    """Solve the sparse system given as (row, col, value) triplets, banded LU."""
    r = np.concatenate([e[0] for e in entries])
    c = np.concatenate([e[1] for e in entries])
    v = np.concatenate([e[2] for e in entries])
    offsets = r - c
    kl = int(max(offsets.max(), 0))
    ku = int(max(-offsets.min(), 0))
    band = np.zeros((kl + ku + 1, N))
    band[ku + offsets, c] = v
    # LAPACK band storage with kl extra rows for the fill of partial pivoting.
    ab = np.zeros((2 * kl + ku + 1, N), order="F")
    ab[kl:] = band
    lu, piv, info = lapack.dgbtrf(ab, kl, ku, overwrite_ab=True)
    if info != 0:
        raise SolverError(
            "the Laplacian system is singular: the constraints do not fix the trajectory"
        )
    x, info = lapack.dgbtrs(lu, kl, ku, rhs, piv)
    # One step of iterative refinement with the same factors.
    residual = rhs - _band_matvec(band, kl, ku, x)
    dx, info = lapack.dgbtrs(lu, kl, ku, residual, piv)
    return x + dx


def _band_matvec(band, kl, ku, x):
    """``K @ x`` for ``K`` in compact band storage ``band[ku + i - j, j]``."""
    out = band[ku][:, None] * x
    for o in range(1, kl + 1):  # below the diagonal: i = j + o
        out[o:] += band[ku + o, :-o, None] * x[:-o]
    for o in range(1, ku + 1):  # above the diagonal: j = i + o
        out[:-o] += band[ku - o, o:, None] * x[o:]
    return out


# ---------------------------------------------------------------- the stage


def _run(state: EditState, params: Mapping[str, Any]) -> EditState:
    points = laplace(
        state.reference,
        state.indices,
        state.targets,
        hard=params["hard"],
        omega=params["omega"],
        weights=params["weights"],
        ends=params["ends"],
        constraint_weights=state.weights,
    )
    return state.replace(points=points)


STAGE = Stage(
    name="laplace",
    run=_run,
    params=(
        Param("hard", bool, True, "meet constraints exactly (--soft: weighted rows, eq 14)",
              flag="--hard/--soft"),
        Param("omega", float, 1.0, "weight of soft constraints", minimum=0,
              exclusive_minimum=True, flag="--omega"),
        Param("weights", str, "uniform", "umbrella weights: uniform 1 or scale 1/l_ij",
              choices=WEIGHTS, flag="--weights"),
        Param("ends", str, "keep", "keep the endpoint rows of eq 3, or drop them (free)",
              choices=ENDS, flag="--ends"),
    ),
    help="Laplacian editing: keep differential coordinates, meet positional constraints.",
)
