"""Reference solutions and peers for the Laplacian editing problem (eq 14).

``piecewise_cubic_solve``
    An exact reference for uniform weights and ``ends="keep"``, with hard
    *or soft* constraints. It extends the idea of
    ``tests/oracles.py::piecewise_cubic_laplace`` (which covers hard
    constraints only) and is written independently of it: the optimal
    displacement ``D = P' - P`` is a cubic polynomial in the sample index on
    every stretch between consecutive constrained samples (the optimality
    conditions are a discrete biharmonic equation there), so ``D`` is fixed
    by a few parameters per stretch: the values ``V_a`` at the constrained
    samples (unknowns with soft constraints, the targets with hard ones),
    two "bubble" coefficients per inner stretch, three polynomial
    coefficients for the stretches before the first and after the last
    constrained sample. Every entry of ``L D`` as a function of those
    parameters is computed analytically (the central second difference of a
    cubic is exactly ``h^2`` times its second derivative; one-sided
    differences at the knots are expanded by hand), so no entry suffers the
    cancellation that limits solvers working on the n samples. The small
    least-squares problem in the parameters (about ``n x 3k`` with a few
    nonzeros per row, column-scaled) is solved by dense QR. Its error is a
    small multiple of machine precision relative to the displacement at any
    n, checked against a dense SVD solve at small n by the benchmark tests
    and against the tests' oracle (hard constraints) in every run.

``naive_penalty``
    The paper's eq 14 as one sparse least-squares system
    ``[L; omega S] P' = [Delta; omega C]``, solved through its normal
    equations ``(A^T A) P' = A^T b`` with :func:`scipy.sparse.linalg.spsolve`
    (SuperLU). Hard constraints are imitated by a large penalty
    (``omega = 1e9``, as the paper author's demo code does).

``naive_eliminated``
    Hard constraints eliminated (the constrained samples moved to the right
    side), then the normal equations of the remaining sparse least-squares
    problem, ``spsolve`` again: the best a normal-equation approach can do.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve

#: Penalty weight that stands for "hard" in the naive solve.
HARD_PENALTY = 1e9


def smooth_path(n: int, d: int = 3, *, seed: int = 7, knots: int = 200) -> np.ndarray:
    """A smooth random-walk-like path, the same curve at every ``n``.

    A Gaussian random walk of ``knots`` steps (seeded), interpolated by a
    cubic spline and sampled at ``n`` evenly spaced parameters.

    Returns
    -------
    ndarray, shape (n, d)
    """
    from scipy.interpolate import CubicSpline

    rng = np.random.default_rng(seed)
    walk = np.cumsum(rng.normal(size=(knots, d)), axis=0)
    return CubicSpline(np.linspace(0.0, 1.0, knots), walk)(np.linspace(0.0, 1.0, n))


def three_constraints(points: np.ndarray, *, seed: int = 11) -> tuple[np.ndarray, np.ndarray]:
    """Start, middle and end sample moved by seeded offsets of size ~1-2.

    Returns
    -------
    indices : ndarray of int, shape (3,)
    targets : ndarray, shape (3, d)
    """
    n, d = points.shape
    rng = np.random.default_rng(seed)
    indices = np.array([0, n // 2, n - 1])
    return indices, points[indices] + rng.uniform(-2.0, 2.0, size=(3, d))


# ------------------------------------------------------------ exact reference


def piecewise_cubic_solve(points, indices, targets, *, hard=True, omega=1.0,
                          constraint_weights=None) -> np.ndarray:
    """Exact eq-14 optimum for uniform weights and kept endpoint rows.

    Parameters
    ----------
    points : array-like, shape (n, d)
        The reference trajectory ``P``, n >= 3.
    indices : array-like of int, shape (k,)
        Constrained samples, unique.
    targets : array-like, shape (k, d)
    hard : bool
        Constrained samples at their targets exactly, or soft rows
        ``omega * w_a * (p'_a - c_a)``.
    omega : float
        Soft weight.
    constraint_weights : array-like, shape (k,), optional
        Per-constraint weights ``w_a`` (default 1).

    Returns
    -------
    ndarray, shape (n, d)
        The optimal ``P'``.
    """
    points = np.asarray(points, dtype=float)
    n, d = points.shape
    order = np.argsort(np.asarray(indices))
    knots = np.asarray(indices, dtype=np.int64)[order]
    shifts = np.asarray(targets, dtype=float)[order] - points[knots]
    k = len(knots)
    w = np.ones(k) if constraint_weights is None else np.asarray(constraint_weights, float)[order]

    # Parameter columns: bubbles (2 per inner stretch of gap >= 2), head and
    # tail polynomials (3 each), then the knot values V_0..V_{k-1}.
    bubbles = [a for a in range(k - 1) if knots[a + 1] - knots[a] >= 2]
    m = 2 * len(bubbles) + 3 * (knots[0] > 0) + 3 * (knots[-1] < n - 1)
    A = np.zeros((n, m + k))
    col = _bubble_columns(A, 0, knots, bubbles)
    _end_columns(A, col, knots)
    _knot_columns(A, m, knots)

    if hard:
        system, rhs = A[:, :m], -A[:, m:] @ shifts
    else:
        penalty = np.zeros((k, m + k))
        penalty[np.arange(k), m + np.arange(k)] = omega * w
        system = np.vstack([A, penalty])
        rhs = np.vstack([np.zeros((n, d)), (omega * w)[:, None] * shifts])
    if system.shape[1]:
        norms = np.linalg.norm(system, axis=0)
        norms[norms == 0] = 1.0
        theta = np.linalg.lstsq(system / norms, rhs, rcond=None)[0] / norms[:, None]
    else:
        theta = np.zeros((0, d))
    values = shifts if hard else theta[m:]
    return points + _evaluate(n, knots, values, theta[:m], bubbles)


def _knot_coef(s: int, n: int) -> float:
    """Row s of L D at a constrained sample: interior rows are
    -(1/2) (D_{s-1} - 2 D_s + D_{s+1}); endpoint rows D_0 - D_1 and
    D_{n-1} - D_{n-2}, i.e. minus the one-sided difference."""
    return -0.5 if 0 < s < n - 1 else -1.0


def _bubble_columns(A: np.ndarray, col: int, knots: np.ndarray, bubbles) -> int:
    """The two bubble columns of each inner stretch, from column ``col``; the next column."""
    n = len(A)
    for a in bubbles:
        s0, s1 = int(knots[a]), int(knots[a + 1])
        h = 1.0 / (s1 - s0)
        u = (np.arange(s0 + 1, s1) - s0) * h
        # phi0 = u (1 - u), phi0'' = -2; phi1 = u (1 - u) (2u - 1), phi1'' = 6 - 12 u.
        A[s0 + 1:s1, col] = h * h
        A[s0 + 1:s1, col + 1] = -0.5 * h * h * (6.0 - 12.0 * u)
        A[s0, col] += _knot_coef(s0, n) * h * (1 - h)
        A[s1, col] += _knot_coef(s1, n) * h * (1 - h)
        A[s0, col + 1] += _knot_coef(s0, n) * h * (1 - h) * (2 * h - 1)
        A[s1, col + 1] += _knot_coef(s1, n) * h * (1 - h) * (1 - 2 * h)
        col += 2
    return col


def _end_columns(A: np.ndarray, col: int, knots: np.ndarray) -> None:
    """The three polynomial columns of the head and of the tail (when free), from ``col``."""
    n = len(A)
    for side in ("head", "tail"):
        if side == "head" and knots[0] > 0:
            s, g, sign, end = int(knots[0]), int(knots[0]), -1, 0
        elif side == "tail" and knots[-1] < n - 1:
            s, g, sign, end = int(knots[-1]), int(n - 1 - knots[-1]), 1, n - 1
        else:
            continue
        h = 1.0 / g
        dist = np.arange(1, g)  # inner samples, by distance from the knot
        v = dist * h
        rows = s + sign * dist
        # f = v^p (v = distance / g): inner rows -(1/2) h^2 f''(v).
        A[rows, col + 1] = -0.5 * h * h * 2.0
        A[rows, col + 2] = -0.5 * h * h * 6.0 * v
        # The knot row sees f at distance 1: h^p.
        for p in (1, 2, 3):
            A[s, col + p - 1] += _knot_coef(s, n) * h**p
        # The path's endpoint row: f(1) - f(1 - h), expanded.
        A[end, col] += h
        A[end, col + 1] += h * (2.0 - h)
        A[end, col + 2] += h * (3.0 - 3.0 * h + h * h)
        col += 3


def _knot_columns(A: np.ndarray, m: int, knots: np.ndarray) -> None:
    """Knot values: piecewise-linear "hat" functions (constant over the head
    and tail), columns ``m`` on. They bend only at knots: at their own knot
    and both neighbouring knots."""
    n, k = len(A), len(knots)
    gaps = np.diff(knots).astype(float)
    for a in range(k):
        s = int(knots[a])
        dl = -1.0 / gaps[a - 1] if a > 0 else 0.0  # D_{s-1} - D_s
        dr = -1.0 / gaps[a] if a < k - 1 else 0.0  # D_{s+1} - D_s
        if 0 < s < n - 1:
            A[s, m + a] += -0.5 * (dl + dr)
        elif s == 0:
            A[s, m + a] += -dr
        else:
            A[s, m + a] += -dl
        if a > 0:
            A[knots[a - 1], m + a] += _knot_coef(knots[a - 1], n) / gaps[a - 1]
        if a < k - 1:
            A[knots[a + 1], m + a] += _knot_coef(knots[a + 1], n) / gaps[a]


def _evaluate(n, knots, values, coefs, bubbles) -> np.ndarray:
    """The displacement ``D`` (n, d) from knot values and polynomial coefficients."""
    d = values.shape[1]
    out = np.empty((n, d))
    for a in range(len(knots) - 1):
        s0, s1 = knots[a], knots[a + 1]
        u = ((np.arange(s0, s1 + 1) - s0) / (s1 - s0))[:, None]
        out[s0:s1 + 1] = values[a] * (1 - u) + values[a + 1] * u
    col = 0
    for a in bubbles:
        s0, s1 = knots[a], knots[a + 1]
        u = ((np.arange(s0 + 1, s1) - s0) / (s1 - s0))[:, None]
        out[s0 + 1:s1] += u * (1 - u) * coefs[col] + u * (1 - u) * (2 * u - 1) * coefs[col + 1]
        col += 2
    if knots[0] > 0:
        g = knots[0]
        v = ((g - np.arange(0, g)) / g)[:, None]
        out[:g] = values[0] + v * coefs[col] + v**2 * coefs[col + 1] + v**3 * coefs[col + 2]
        col += 3
    if knots[-1] < n - 1:
        s, g = knots[-1], n - 1 - knots[-1]
        v = ((np.arange(s + 1, n) - s) / g)[:, None]
        out[s + 1:] = values[-1] + v * coefs[col] + v**2 * coefs[col + 1] + v**3 * coefs[col + 2]
    out[knots] = values
    return out


# --------------------------------------------------------------------- peers


def uniform_laplacian(n: int) -> sp.csr_matrix:
    """The uniform-weight path Laplacian of eq 3, ``(n, n)`` sparse."""
    off = np.full(n - 1, -0.5)
    lower, upper = off.copy(), off.copy()
    upper[0] = -1.0  # row 0: p_0 - p_1
    lower[-1] = -1.0  # row n-1: p_{n-1} - p_{n-2}
    return sp.diags([lower, np.ones(n), upper], [-1, 0, 1], format="csr")


def naive_penalty(points, indices, targets, *, omega, constraint_weights=None) -> np.ndarray:
    """Eq 14 through the normal equations, one ``spsolve`` (see module docstring)."""
    points = np.asarray(points, dtype=float)
    n = len(points)
    k = len(indices)
    w = np.ones(k) if constraint_weights is None else np.asarray(constraint_weights, float)
    L = uniform_laplacian(n)
    S = sp.csr_matrix((omega * w, (np.arange(k), np.asarray(indices))), shape=(k, n))
    A = sp.vstack([L, S], format="csc")
    b = np.vstack([L @ points, (omega * w)[:, None] * np.asarray(targets, float)])
    return spsolve((A.T @ A).tocsc(), A.T @ b)


def naive_eliminated(points, indices, targets) -> np.ndarray:
    """Hard constraints eliminated, then normal equations and ``spsolve``."""
    points = np.asarray(points, dtype=float)
    n = len(points)
    indices = np.asarray(indices)
    free = np.setdiff1d(np.arange(n), indices)
    L = uniform_laplacian(n).tocsc()
    Lf, Lc = L[:, free], L[:, indices]
    rhs = L @ points - Lc @ np.asarray(targets, float)
    out = points.copy()
    out[indices] = targets
    out[free] = spsolve((Lf.T @ Lf).tocsc(), Lf.T @ rhs)
    return out
