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
from laptraj.stages.base import EditState, Param, Stage, check_problem

WEIGHTS = ("uniform", "scale")
ENDS = ("keep", "free")

#: Systems of at least this many unknowns (two per sample) get one step of
#: iterative refinement. Below it the plain solve is already within about
#: 1e-10 of the exact optimum (measured against the oracle in
#: tests/oracles.py); above it refinement brings n = 1e6 from about 1e-7 to
#: 1e-11.
REFINE_FROM = 400_000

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
    points, indices, targets = check_problem(points, indices, targets, "laplace")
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
    if not hard:
        penalties = omega * constraint_weights
        if penalties.min() < 1e-100 or penalties.max() > 1e100:
            raise InputError("soft constraint weights (omega times weight) must lie between "
                             f"1e-100 and 1e100, got {penalties.min():g} to {penalties.max():g}")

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


def _row_mask(n: int, ends: str) -> np.ndarray:
    rows = np.ones(n, dtype=bool)
    if ends == "free" and n > 2:
        rows[0] = rows[-1] = False
    return rows


def _alpha(n: int, indices: np.ndarray) -> float:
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
    n = len(a)
    fixed = np.zeros(n, dtype=bool)
    fixed[indices] = True
    if fixed.all():
        return shifts.copy()
    rows = _row_mask(n, ends)
    alpha = _alpha(n, indices)
    free = ~fixed
    # Unknowns, sample by sample: s_j (scaled residual of row j) at 2j, x_j at
    # 2j + 1. The band is filled diagonal by diagonal; ab[kl + ku + i - j, j]
    # holds K[i, j] (LAPACK's layout, with kl rows of room for pivoting fill).
    kl = ku = 3
    N = 2 * n
    ab = np.zeros((2 * kl + ku + 1, N), order="F")
    diag = lambda offset: ab[kl + ku + offset]  # noqa: E731 - row of one diagonal
    ra = np.where(rows, a, 0.0)
    rb = np.where(rows, b, 0.0)
    # Row equations (row 2i): alpha s_i + x_i - a_i x_{i-1} - b_i x_{i+1} = 0,
    # or s_i = 0 for a dropped endpoint row.
    diag(0)[0::2] = np.where(rows, alpha, 1.0)
    diag(-1)[1::2] = rows
    diag(1)[1:-2:2] = -ra[1:]
    diag(-3)[3::2] = -rb[:-1]
    # Column equations (row 2j + 1): sum_i L_ij s_i = 0 for free j, x_j = shift
    # for constrained j.
    diag(0)[1::2] = fixed
    diag(1)[0::2] = free & rows
    diag(-1)[2::2] = np.where(free[:-1], -ra[1:], 0.0)
    diag(3)[0:-2:2] = np.where(free[1:], -rb[:-1], 0.0)
    rhs = np.zeros((N, shifts.shape[1]))
    rhs[2 * indices + 1] = shifts

    def matvec(v):
        s, x = v[0::2], v[1::2]
        out = np.empty_like(v)
        lx = x.copy()
        lx[1:] -= a[1:, None] * x[:-1]
        lx[:-1] -= b[:-1, None] * x[1:]
        out[0::2] = np.where(rows, alpha, 1.0)[:, None] * s + rows[:, None] * lx
        rs = np.where(rows[:, None], s, 0.0)
        lts = rs.copy()
        lts[:-1] -= a[1:, None] * rs[1:]
        lts[1:] -= b[:-1, None] * rs[:-1]
        out[1::2] = np.where(free[:, None], lts, x)
        return out

    solution = _factor_and_solve(ab, kl, ku, rhs, matvec)
    return solution[1::2]


def _solve_soft(a, b, indices, shifts, penalties, ends):
    n, d = len(a), shifts.shape[1]
    rows = _row_mask(n, ends)
    alpha = min(_alpha(n, indices), float(np.min(penalties)))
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
    # Soft rows w_c (x_c - shift_c), with the scaled residual written as
    # q_c = w_c * (their s): (alpha / w_c^2) q_c + x_c = shift_c, and q_c in
    # column c. The same system, scaled so that large weights tend smoothly to
    # a Lagrange multiplier for a hard constraint instead of swamping the
    # pivots (a weight of 1e9 stays accurate).
    entries.append((sq, sq, alpha / penalties / penalties))
    entries.append((sq, sx[indices], np.ones(len(indices))))
    entries.append((sx[indices], sq, np.ones(len(indices))))
    rhs = np.zeros((N, d))
    rhs[sq] = shifts
    diag_s = np.where(rows, alpha, 1.0)[:, None]
    q_diag = (alpha / penalties / penalties)[:, None]

    def matvec(v):
        s, x, q = v[sr], v[sx], v[sq]
        out = np.empty_like(v)
        lx = x.copy()
        lx[1:] -= a[1:, None] * x[:-1]
        lx[:-1] -= b[:-1, None] * x[1:]
        out[sr] = diag_s * s + rows[:, None] * lx
        rs = np.where(rows[:, None], s, 0.0)
        lts = rs.copy()
        lts[:-1] -= a[1:, None] * rs[1:]
        lts[1:] -= b[:-1, None] * rs[:-1]
        lts[indices] += q
        out[sx] = lts
        out[sq] = q_diag * q + x[indices]
        return out

    solution = _banded_solve(N, entries, rhs, matvec)
    return solution[sx]


def _banded_solve(N, entries, rhs, matvec):
    """Solve the sparse system given as (row, col, value) triplets, banded LU."""
    offsets = [r - c for r, c, _ in entries]
    kl = int(max(max(o.max(initial=0) for o in offsets), 0))
    ku = int(max(-min(o.min(initial=0) for o in offsets), 0))
    ab = np.zeros((2 * kl + ku + 1, N), order="F")
    for (_, c, v), o in zip(entries, offsets, strict=True):
        ab[kl + ku + o, c] = v
    return _factor_and_solve(ab, kl, ku, rhs, matvec)


def _factor_and_solve(ab, kl, ku, rhs, matvec):
    """Banded LU with partial pivoting, a solve, and one refinement step.

    ``ab`` is in LAPACK's band layout with ``kl`` spare rows; ``matvec``
    multiplies by the system matrix, for the refinement residual.
    """
    lu, piv, info = lapack.dgbtrf(ab, kl, ku, overwrite_ab=True)
    if info != 0:
        raise SolverError(
            "the Laplacian system is singular: the constraints do not fix the trajectory"
        )
    x, info = lapack.dgbtrs(lu, kl, ku, rhs, piv)
    if len(rhs) < REFINE_FROM:
        return x
    residual = rhs - matvec(x)
    dx, info = lapack.dgbtrs(lu, kl, ku, residual, piv, overwrite_b=True)
    return x + dx


# ---------------------------------------------------------------- the stage


def _run(state: EditState, params: Mapping[str, Any]) -> EditState:
    from laptraj.orientation import edit_stage_state

    if len(state.indices) == 0:  # orientation constraints only: positions keep the reference
        return edit_stage_state(state.replace(points=state.reference))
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
    state = state.replace(points=points, figures=solve_figures(state, points, params))
    return edit_stage_state(state)


def solve_figures(state: EditState, points: np.ndarray, params: Mapping[str, Any]) -> dict:
    """The laplace stage's report figures, measured on its result.

    ``objective`` is eq 14's value, ``||L P' - Delta||^2`` over the kept rows
    plus, with soft constraints, ``sum (omega w_c)^2 ||p'_c - c||^2``;
    ``constraint_error`` the largest distance of a constrained sample from
    its target.
    """
    reference, hard = state.reference, params["hard"]
    a, b = laplacian_coefficients(reference, params["weights"])
    move = points - reference
    lx = move.copy()
    lx[1:] -= a[1:, None] * move[:-1]
    lx[:-1] -= b[:-1, None] * move[1:]
    rows = _row_mask(len(points), params["ends"])
    miss = np.linalg.norm(points[state.indices] - state.targets, axis=1)
    objective = float(np.sum(lx[rows] ** 2))
    if not hard:
        objective += float(np.sum((params["omega"] * state.weights * miss) ** 2))
    unknowns = 2 * len(points) + (0 if hard else len(state.indices))
    return {
        "solver": "augmented banded LU",
        "constraints": "hard" if hard else "soft",
        "unknowns": unknowns,
        "refinement": unknowns >= REFINE_FROM,
        "objective": objective,
        "constraint_error": float(miss.max()),
        "largest_move": float(np.linalg.norm(move, axis=1).max()),
    }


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
    help="Laplacian editing: keep differential coordinates, meet positional constraints; "
    "orientations keep their neighbour relative rotations and meet orientation "
    "constraints exactly.",
    edits_orientation=True,
    supports=frozenset({"position", "orientation"}),
)
