"""Laplacian editing (eq 14) solved through the structure of its optimum.

With uniform weights, the optimality conditions of ``min ||L D||^2`` (``D`` the
displacement ``P' - P``) say that the residual ``r = L D`` is harmonic at every
free sample: written as ``rho`` (``rho_i = r_i`` on interior rows, twice the
residual on a kept endpoint row, zero on a dropped one) it is linear in the
sample index on every stretch between consecutive constrained samples
("knots") and constant before the first and after the last one. ``D`` then
solves ``-(1/2) (D_{i-1} - 2 D_i + D_{i+1}) = rho_i`` on each stretch: a cubic
in the index (a quadratic before the first and after the last knot with
``ends: keep``, a straight line with ``ends: free``). Everything is fixed by the
values ``rho_a`` and ``V_a = D`` at the k knots:

* hard constraints: ``V`` are the shifts; the knot rows of ``L D = r`` give a
  symmetric, strictly diagonally dominant tridiagonal system ``T rho = -B V``
  (the moment equations of a cubic spline);
* soft rows ``omega w_a (p'_a - c_a)``: the knot columns of ``L^T r + w^2 (V -
  shift) = 0`` add ``B rho - 2 w^2 (V - shift) = 0``, a 2k-unknown banded
  system (bandwidth 3), equilibrated and solved by LU with partial pivoting
  plus one step of iterative refinement.

Evaluating the cubics is O(n) in blocks: each run of samples inside one block
and one stretch is one matrix product of a fixed exact basis with the cubic,
shifted to the run's start (64 consecutive samples per row of the product),
written into a scratch block that stays in cache; one addition of the
reference then writes the block's result, and the block's sum (``einsum``'s
vectorised one, about 0.7 of the time of numpy's pairwise ``add.reduce``),
taken while it is in cache, checks that it and the reference are finite: the
solve reads the reference and writes the result once each, with two passes in
cache (the products and the sum) besides. Only numpy is needed for up to
:data:`DENSE_KNOTS` knots; larger knot systems use ``scipy.linalg.solve_banded``.

:class:`LaplaceSystem` is the factor-once, solve-many interface for any
weights: it chooses this closed form (uniform weights, n >= 3) or the banded
augmented solve (:mod:`laptraj.solvers.banded`) and reuses everything that does
not depend on the targets.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from laptraj._validate import check_points, check_targets
from laptraj._validate import constraint_weights as check_constraint_weights
from laptraj.errors import ConstraintError, InputError, SolverError
from laptraj.solvers.banded import REFINE_FROM, BandedLaplace, ReducedLaplace, row_mask

WEIGHTS = ("uniform", "scale")
ENDS = ("keep", "free")
METHODS = ("auto", "closed", "reduced", "banded")

#: Knot systems of at most this many knots are solved densely with numpy.
DENSE_KNOTS = 64
#: Samples per block when evaluating the cubics (the block's products, its
#: reference rows and its result stay in cache between the block's passes); a power
#: of two, so the block's polynomial basis is exact. Measured at n = 1e6, d = 3 (CPU
#: time against the same run's ``P + D``): 16384 to 131072 samples evaluate alike;
#: 65536 has a quarter of the runs of 16384 to lay out and shift (0.25 ms less).
BLOCK = 65536
#: Most values one product of :func:`evaluate` writes: OpenBLAS runs a product of
#: more than 4 * 65536 multiply-adds on several threads, whose start-up and
#: spinning cost more than such a product does (measured, CPU time per value of a
#: (rows, 4) @ (4, 48) product: 0.54 ns up to this size, 0.61 ns at twice, 1.6 ns at
#: four times it).
PRODUCT_VALUES = 65536
#: Paths of at most this many samples (and at most one block) are evaluated per
#: sample, without the runs' set-up.
PER_SAMPLE = 8192
#: Samples per row of a run's product (:func:`_grouped`); a power of two.
GROUP = 64
#: Blocks meeting at most this many stretches are evaluated stretch by stretch
#: (one small matrix product each), others per sample. Measured at n = 1e6 (hard,
#: CPU): 128 takes the time of 16 on blocks of 16384 samples at 1000, 3000 and 6000
#: knots; 64 takes 1.7 times that at 1000 knots, 256 1.2 times at 3000.
BLOCK_RUNS = 128
#: :class:`LaplaceSystem` keeps the (n, k) response matrix when n * k is at most
#: this and k at most ``RESPONSE_KNOTS``.
RESPONSE_LIMIT = 1_000_000
RESPONSE_KNOTS = 32
#: Largest scaled residual of the soft knot system accepted after refinement;
#: above it the banded solve is used instead.
SOFT_RESIDUAL_LIMIT = 1e-12
#: Soft rows much weaker than the Laplacian rows leave the knot system's
#: translation mode determined only by the tiny ``w^2`` terms, and the closed
#: form loses accuracy (measured: 1e-6 at ``w^2 g^3 = 5e-13``, 4e-15 at 5e-3,
#: ``g`` the longest stretch). Below this value of ``min(w)^2 * g^3`` the banded
#: solve is used.
SOFT_STIFFNESS_LIMIT = 1e-3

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
    if weights not in WEIGHTS:
        raise InputError(f"`weights` must be one of {', '.join(WEIGHTS)}, got {weights!r}")
    return coefficients_from_edges(len(points), edge_weights(points, weights))


def coefficients_from_edges(n: int, edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`laplacian_coefficients` from the edge weights of :func:`edge_weights`:
    ``a_i = w_{i-1,i} / (w_{i-1,i} + w_{i,i+1})`` (``w_prev / (w_prev + w_next)``
    with ``w = 1/l`` is ``l_next / (l_prev + l_next)``)."""
    a = np.full(n, 0.5)
    if n > 2:
        a[1:-1] = edges[:-1] / (edges[:-1] + edges[1:])
    if n:
        a[0], a[-1] = 0.0, 1.0
    return a, 1.0 - a


def edge_weights(points: np.ndarray, weights: str = "uniform") -> np.ndarray:
    """Umbrella weights ``w_{i,i+1}`` of the path's edges, shape (n - 1,).

    The coefficients of :func:`laplacian_coefficients` are ``a_i = w_{i-1,i} /
    (w_{i-1,i} + w_{i,i+1})``: 1 for uniform weights, ``1 / l`` (segments
    shorter than :data:`MIN_SEGMENT_FRACTION` of the path counted as that
    long) for scale-dependent ones.
    """
    n = len(points)
    if weights != "scale" or n < 3:
        return np.ones(max(n - 1, 0))
    steps = np.diff(points, axis=0)
    lengths = np.einsum("ij,ij->i", steps, steps)  # one pass, no squared temporary
    del steps
    np.sqrt(lengths, out=lengths)
    total = lengths.sum()
    if not total > 0:
        return np.ones(n - 1)
    np.maximum(lengths, MIN_SEGMENT_FRACTION * total, out=lengths)
    return np.reciprocal(lengths, out=lengths)


# ------------------------------------------------------------ closed form


def _alpha(g):
    """Coefficient of rho at the knot in the one-sided difference into a stretch of gap g."""
    return (g - 1.0) * (2.0 * g - 1.0) / (3.0 * g)


def _beta(g):
    """Coefficient of rho at the far knot in the same difference."""
    return (g - 1.0) * (g + 1.0) / (3.0 * g)


class _Fallback(Exception):
    """The closed form's knot system is not accurate enough: use the banded solve."""


def _equilibrate(band: np.ndarray, u: int) -> tuple[np.ndarray, np.ndarray]:
    """Scale the band in place, columns then rows; the column and row scales.

    Two-sided equilibration so that partial pivoting sees entries of
    comparable size (``band[u + i - j, j]`` holds ``A[i, j]``).
    """
    width, N = band.shape
    dense_index = np.arange(N)
    col = np.abs(band).max(axis=0)
    col[col == 0] = 1.0
    band /= col
    rowmax = np.zeros(N)
    for o in range(width):
        rows = dense_index + (o - u)
        ok = (rows >= 0) & (rows < N)
        np.maximum.at(rowmax, rows[ok], np.abs(band[o, ok]))
    rowmax[rowmax == 0] = 1.0
    for o in range(width):
        rows = dense_index + (o - u)
        ok = (rows >= 0) & (rows < N)
        band[o, ok] /= rowmax[rows[ok]]
    return col, rowmax


def _equilibrate_dense(matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_equilibrate` for a dense matrix: scaled in place, columns then rows."""
    col = np.abs(matrix).max(axis=0)
    col[col == 0] = 1.0
    matrix /= col
    row = np.abs(matrix).max(axis=1)
    row[row == 0] = 1.0
    matrix /= row[:, None]
    return col, row


class ClosedForm:
    """The uniform-weight optimum from its knot values (see the module docstring).

    Parameters
    ----------
    n : int
        Number of samples, n >= 3.
    knots : ndarray of int, shape (k,)
        Sorted unique constrained samples (k >= 2 with ``ends="free"``).
    penalties : ndarray, shape (k,), optional
        Soft weights ``omega * w_a``; ``None`` for hard constraints.
    ends : {"keep", "free"}
    """

    #: The knot system as a dense matrix (small systems), else None.
    dense: np.ndarray | None

    def __init__(self, n: int, knots: np.ndarray, penalties=None, ends: str = "keep"):
        self.n, self.knots, self.penalties, self.ends = n, knots, penalties, ends
        k = len(knots)
        self.k = k
        s = knots.astype(float)
        g = np.diff(s)
        self.gaps = g
        self.head, self.tail = float(knots[0]), float(n - 1 - knots[-1])
        free = ends == "free"
        # Knot rows of L D = r, scaled to be symmetric: 2 rho + dl + dr = 0 at an
        # interior sample, rho / 2 + d = 0 at a path end (one side only).
        interior = (knots > 0) & (knots < n - 1)
        tdiag = np.where(interior, 2.0, 0.5)
        alpha = _alpha(g)
        tdiag[1:] += alpha
        tdiag[:-1] += alpha
        if not free:
            if self.head > 0:
                tdiag[0] += 2.0 * self.head - 1.5
            if self.tail > 0:
                tdiag[-1] += 2.0 * self.tail - 1.5
        toff = _beta(g)
        inverse_gaps = 1.0 / g
        bdiag = np.zeros(k)
        bdiag[1:] -= inverse_gaps
        bdiag[:-1] -= inverse_gaps
        self.bdiag, self.boff = bdiag, inverse_gaps
        self.forced = np.zeros(k, dtype=bool)
        if free:
            # No endpoint row, or a free slope beyond the outer knots: rho = 0 there.
            self.forced[[0, -1]] = True
        self.soft = penalties is not None
        if self.soft:
            longest = max(float(g.max(initial=1.0)), self.head, self.tail, 1.0)
            if float(np.min(penalties)) ** 2 * longest**3 < SOFT_STIFFNESS_LIMIT:
                raise _Fallback
            self._build_soft(tdiag, toff)
        else:
            self._build_hard(tdiag, toff)

    # ------------------------------------------------------------- assembly

    def _build_hard(self, tdiag, toff):
        k = self.k
        upper, lower = np.zeros(k), np.zeros(k)  # upper[j]: T[j-1, j]; lower[j]: T[j+1, j]
        upper[1:], lower[:-1] = toff, toff
        f = self.forced
        tdiag = tdiag.copy()
        tdiag[f] = 1.0
        # Forced rows: rho_a = 0 alone.
        upper[1:][f[:-1]] = 0.0
        lower[:-1][f[1:]] = 0.0
        self.lower = self.upper = 1
        self.size = k
        if k <= DENSE_KNOTS:  # tridiagonal, assembled dense directly
            dense = np.diag(tdiag)
            inner = np.arange(k - 1)
            dense[inner, inner + 1] = upper[1:]
            dense[inner + 1, inner] = lower[:-1]
            self.dense, self.inverse = dense, np.linalg.inv(dense)
        else:
            self.bands, self.dense = np.vstack([upper, tdiag, lower]), None

    def _build_soft(self, tdiag, toff):
        k, f = self.k, self.forced
        w2 = self.penalties**2
        N = 2 * k
        # Unknowns interleaved: rho_a at 2a, x_a = V_a - shift_a at 2a + 1. A small
        # system is assembled dense; a large one as a band (band[u + i - j, j]
        # holds A[i, j], u = l = 3).
        u = 3
        small = N <= 2 * DENSE_KNOTS
        matrix = np.zeros((N, N) if small else (7, N))

        def put(rows, cols, values):
            if small:
                matrix[rows, cols] = values
            else:
                matrix[u + rows - cols, cols] = values

        a = np.arange(k)
        rr = 2 * a  # row equations
        td = np.where(f, 1.0, tdiag)
        put(rr, rr, td)
        live = ~f
        put(rr[live], rr[live] + 1, self.bdiag[live])
        nxt = a[:-1][live[:-1]]
        put(2 * nxt, 2 * nxt + 2, toff[nxt])  # rho_{a+1}
        put(2 * nxt, 2 * nxt + 3, self.boff[nxt])  # x_{a+1}
        prv = a[1:][live[1:]]
        put(2 * prv, 2 * prv - 2, toff[prv - 1])  # rho_{a-1}
        put(2 * prv, 2 * prv - 1, self.boff[prv - 1])  # x_{a-1}
        # Column equations B rho - 2 w^2 x = 0 (equilibrated below).
        cr = 2 * a + 1
        put(cr, cr - 1, self.bdiag)
        put(cr, cr, -2.0 * w2)
        put(cr[:-1], cr[:-1] + 1, self.boff)  # rho_{a+1}
        put(cr[1:], cr[1:] - 3, self.boff)  # rho_{a-1}
        self.lower = self.upper = 3
        self.size = N
        if small:
            self.colscale, self.rowscale = _equilibrate_dense(matrix)
            self.dense, self.inverse = matrix, np.linalg.inv(matrix)
        else:
            self.colscale, self.rowscale = _equilibrate(matrix, u)
            self.bands, self.dense = matrix, None

    def _matvec(self, x):
        if self.dense is not None:
            return self.dense @ x
        size, u = self.size, self.upper
        width = self.lower + u + 1
        out = np.zeros_like(x)
        for o in range(width):
            off = o - u  # row = col + off
            lo, hi = max(0, -off), min(size, size - off)
            if hi <= lo:
                continue
            out[lo + off:hi + off] += self.bands[o, lo:hi, None] * x[lo:hi]
        return out

    def _solve_small(self, rhs):
        if self.dense is not None:
            return self.inverse @ rhs
        from scipy.linalg import solve_banded

        return solve_banded((self.lower, self.upper), self.bands, rhs, check_finite=False)

    # ---------------------------------------------------------------- solve

    def knot_values(self, shifts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``rho`` and ``V`` at the knots, each (k, d), for shifts (k, d)."""
        bv = self.bdiag[:, None] * shifts
        bv[1:] += self.boff[:, None] * shifts[:-1]
        bv[:-1] += self.boff[:, None] * shifts[1:]
        bv[self.forced] = 0.0
        if not self.soft:
            return self._solve_small(-bv), shifts
        rhs = np.zeros((self.size, shifts.shape[1]))
        rhs[0::2] = -bv
        rhs /= self.rowscale[:, None]
        y = self._solve_small(rhs)
        residual = rhs - self._matvec(y)
        y += self._solve_small(residual)
        scale = np.abs(rhs).max() + np.abs(self._matvec(np.abs(y))).max()
        if np.abs(rhs - self._matvec(y)).max() > SOFT_RESIDUAL_LIMIT * max(scale, 1e-300):
            raise _Fallback
        y /= self.colscale[:, None]
        return y[0::2], shifts + y[1::2]

    def coefficients(self, rho, values):
        """Per-stretch cubics: origins, signed lengths and coefficients (S, 4, d)."""
        k, g = self.k, self.gaps
        d = values.shape[1]
        knots = self.knots.astype(float)
        starts: list[Any] = []
        origins: list[Any] = []
        lengths: list[Any] = []
        coefs: list[Any] = []
        if self.head > 0:
            starts.append([0.0])
            origins.append([knots[0]])
            lengths.append([-self.head])
            coefs.append(self._end_cubic(rho, values, 0))
        if k > 1:
            c = np.zeros((k - 1, 4, d))
            g2 = (g * g)[:, None]
            r0, r1 = rho[:-1], rho[1:]
            c[:, 0] = values[:-1]
            c[:, 1] = values[1:] - values[:-1] + g2 / 3.0 * (2.0 * r0 + r1)
            c[:, 2] = -g2 * r0
            c[:, 3] = g2 / 3.0 * (r0 - r1)
            starts.append(knots[:-1])
            origins.append(knots[:-1])
            lengths.append(g)
            coefs.append(c)
        starts.append([knots[-1]])
        origins.append([knots[-1]])
        lengths.append([max(self.tail, 1.0)])
        coefs.append(self._end_cubic(rho, values, -1))
        return (np.concatenate(starts), np.concatenate(origins), np.concatenate(lengths),
                np.concatenate(coefs))

    def _end_cubic(self, rho, values, end: int) -> np.ndarray:
        """The cubic (1, 4, d) beyond the first (``end`` 0) or last (-1) knot.

        Beyond the last knot with no tail it is the constant last value.
        """
        g = self.gaps
        inner = 1 if end == 0 else -2
        c = np.zeros((1, 4, values.shape[1]))
        c[0, 0] = values[end]
        h = self.head if end == 0 else self.tail
        if h > 0:
            if self.ends == "free":
                slope = (values[inner] - values[end]) / g[end] + rho[inner] * _beta(g[end])
                c[0, 1] = -h * slope
            else:
                c[0, 1] = rho[end] * (2.0 * h * h - 0.5 * h)
                c[0, 2] = -rho[end] * h * h
        return c

    def displacement(self, shifts: np.ndarray, base: np.ndarray | None = None) -> np.ndarray:
        """``base + D`` (or ``D`` alone) for shifts (k, d) in knot order."""
        return self.displacement_and_sum(shifts, base)[0]

    def displacement_and_sum(self, shifts: np.ndarray, base: np.ndarray | None = None):
        """:meth:`displacement` and the sum of its values (finite when every value is;
        an overflow of huge finite values makes it infinite, see :func:`evaluate`)."""
        rho, values = self.knot_values(shifts)
        starts, origins, lengths, coefs = self.coefficients(rho, values)
        return evaluate(self.n, starts.astype(np.intp), origins, lengths, coefs, base,
                        with_sum=True)


#: Constraints on at most this many knots use :class:`TinyClosedForm` (hard) or
#: :class:`TinySoftClosedForm` (soft).
TINY_KNOTS = 8


class TinyClosedForm(ClosedForm):
    """:class:`ClosedForm` for hard constraints on a few knots, in Python numbers.

    The same knot rows ``T rho = -B V`` (tridiagonal and diagonally dominant,
    solved by elimination without pivoting) and the same cubics, with the
    per-knot quantities as Python floats: for a few knots every numpy call
    costs more than its arithmetic. Only the evaluation (:func:`evaluate`) is
    numpy.
    """

    def __init__(self, n: int, knots: np.ndarray, ends: str = "keep"):
        self.n, self.knots, self.penalties, self.ends = n, knots, None, ends
        self.soft, self.dense = False, None
        ks = knots.tolist()
        k = self.k = self.size = len(ks)
        g = self._g = [float(b - a) for a, b in zip(ks[:-1], ks[1:], strict=True)]
        self.head, self.tail = float(ks[0]), float(n - 1 - ks[-1])
        free = ends == "free"
        diag = [2.0 if 0 < i < n - 1 else 0.5 for i in ks]
        for j, gap in enumerate(g):
            alpha = (gap - 1.0) * (2.0 * gap - 1.0) / (3.0 * gap)
            diag[j] += alpha
            diag[j + 1] += alpha
        if not free:
            if self.head > 0:
                diag[0] += 2.0 * self.head - 1.5
            if self.tail > 0:
                diag[-1] += 2.0 * self.tail - 1.5
        beta = [(gap - 1.0) * (gap + 1.0) / (3.0 * gap) for gap in g]
        self._inv = [1.0 / gap for gap in g]
        # Free ends: rho = 0 at the outer knots (identity rows).
        self._forced = [free and j in (0, k - 1) for j in range(k)]
        up = [0.0 if self._forced[j] else beta[j] for j in range(k - 1)]  # T[j, j+1]
        self._lo = [0.0 if self._forced[j + 1] else beta[j] for j in range(k - 1)]
        if free:
            diag[0] = diag[-1] = 1.0
        self._diag, self._beta = diag, beta
        pivots, ratios = [diag[0]], []
        for j in range(k - 1):
            ratios.append(up[j] / pivots[j])
            pivots.append(diag[j + 1] - self._lo[j] * ratios[j])
        self._pivots, self._ratios = pivots, ratios

    def _rho(self, values: list) -> list:
        """``rho`` per knot (lists of d) from ``T rho = -B V``."""
        k, lo, pivots, ratios = self.k, self._lo, self._pivots, self._ratios
        rows = self._minus_bv(values)
        y = [[r / pivots[0] for r in rows[0]]]
        for j in range(1, k):
            y.append([(r - lo[j - 1] * p) / pivots[j]
                      for r, p in zip(rows[j], y[j - 1], strict=True)])
        for j in range(k - 2, -1, -1):
            y[j] = [a - ratios[j] * b for a, b in zip(y[j], y[j + 1], strict=True)]
        return y

    def _minus_bv(self, values: list) -> list:
        """``-B V`` per knot (lists of d), zero on a forced row."""
        k, inv = self.k, self._inv
        rows = []
        for j in range(k):
            if self._forced[j]:
                rows.append([0.0] * len(values[j]))
                continue
            bdiag = -(inv[j - 1] if j else 0.0) - (inv[j] if j < k - 1 else 0.0)
            row = [bdiag * v for v in values[j]]
            if j:
                row = [r + inv[j - 1] * v for r, v in zip(row, values[j - 1], strict=True)]
            if j < k - 1:
                row = [r + inv[j] * v for r, v in zip(row, values[j + 1], strict=True)]
            rows.append([-r for r in row])
        return rows

    def _pieces(self, rho: list, values: list):
        """:meth:`ClosedForm.coefficients` from Python lists."""
        ks, g, k = self.knots.tolist(), self._g, self.k
        d = len(values[0])
        zero = [0.0] * d
        starts, origins, lengths, coefs = [], [], [], []
        if self.head > 0:
            starts.append(0)
            origins.append(ks[0])
            lengths.append(-self.head)
            coefs.append(self._end(rho, values, 0, self.head, zero))
        for j, gap in enumerate(g):
            g2 = gap * gap
            r0, r1, v0, v1 = rho[j], rho[j + 1], values[j], values[j + 1]
            coefs.append([v0,
                          [b - a + g2 / 3.0 * (2.0 * p + q)
                           for a, b, p, q in zip(v0, v1, r0, r1, strict=True)],
                          [-g2 * p for p in r0],
                          [g2 / 3.0 * (p - q) for p, q in zip(r0, r1, strict=True)]])
            starts.append(ks[j])
            origins.append(ks[j])
            lengths.append(gap)
        starts.append(ks[-1])
        origins.append(ks[-1])
        lengths.append(max(self.tail, 1.0))
        coefs.append(self._end(rho, values, k - 1, self.tail, zero))
        return (np.array(starts, dtype=np.intp), np.array(origins, dtype=float),
                np.array(lengths), np.array(coefs))

    def _end(self, rho, values, end: int, h: float, zero: list) -> list:
        """The cubic beyond the first (``end`` 0) or last knot (:meth:`ClosedForm._end_cubic`)."""
        if h <= 0:
            return [values[end], zero, zero, zero]
        if self.ends == "free":
            inner, gap = (1, self._g[0]) if end == 0 else (end - 1, self._g[-1])
            beta = (gap - 1.0) * (gap + 1.0) / (3.0 * gap)
            slope = [(a - b) / gap + r * beta
                     for a, b, r in zip(values[inner], values[end], rho[inner], strict=True)]
            return [values[end], [-h * s for s in slope], zero, zero]
        r = rho[end]
        return [values[end], [p * (2.0 * h * h - 0.5 * h) for p in r],
                [-p * h * h for p in r], zero]

    def displacement_and_sum(self, shifts: np.ndarray, base: np.ndarray | None = None):
        values = np.asarray(shifts, dtype=float).tolist()
        starts, origins, lengths, coefs = self._pieces(self._rho(values), values)
        return evaluate(self.n, starts, origins, lengths, coefs, base, with_sum=True)


class TinySoftClosedForm(TinyClosedForm):
    """:class:`ClosedForm` for soft constraints on a few knots, set up in Python numbers.

    The same 2k-unknown knot system as :meth:`ClosedForm._build_soft` (rows
    ``T rho + B x = -B shift``, columns ``B rho - 2 w^2 x = 0``, ``x = V -
    shift``), assembled from the per-knot quantities of :class:`TinyClosedForm`
    as Python numbers (for a few knots, the numpy assembly's dozens of calls cost
    several times its arithmetic), then equilibrated, inverted and solved with one
    step of iterative refinement and the same residual test
    (:data:`SOFT_RESIDUAL_LIMIT`; the banded solve above it) as the numpy form.
    """

    def __init__(self, n: int, knots: np.ndarray, penalties: np.ndarray, ends: str = "keep"):
        super().__init__(n, knots, ends)
        self.penalties, self.soft = penalties, True
        w = penalties.tolist()
        longest = max(max(self._g, default=1.0), self.head, self.tail, 1.0)
        if min(w) ** 2 * longest**3 < SOFT_STIFFNESS_LIMIT:
            raise _Fallback
        k, inv, beta, forced = self.k, self._inv, self._beta, self._forced
        size = self.size = 2 * k
        a = [[0.0] * size for _ in range(size)]
        for j in range(k):
            r, c = 2 * j, 2 * j + 1
            bdiag = -(inv[j - 1] if j else 0.0) - (inv[j] if j < k - 1 else 0.0)
            if forced[j]:
                a[r][r] = 1.0
            else:
                a[r][r], a[r][c] = self._diag[j], bdiag
                if j < k - 1:
                    a[r][r + 2], a[r][r + 3] = beta[j], inv[j]
                if j:
                    a[r][r - 2], a[r][r - 1] = beta[j - 1], inv[j - 1]
            a[c][r], a[c][c] = bdiag, -2.0 * w[j] * w[j]
            if j < k - 1:
                a[c][r + 2] = inv[j]
            if j:
                a[c][r - 2] = inv[j - 1]
        matrix = np.array(a)
        self.colscale, self.rowscale = _equilibrate_dense(matrix)
        self._matrix = self.dense = matrix
        self.inverse = np.linalg.inv(matrix)

    def _knots(self, values: list) -> tuple[list, list]:
        """``rho`` and ``V`` per knot (lists of d) for the shifts ``values``."""
        rhs = np.zeros((self.size, len(values[0])))
        rhs[0::2] = self._minus_bv(values)
        rhs /= self.rowscale[:, None]
        matrix, inverse = self._matrix, self.inverse
        y = inverse @ rhs
        y += inverse @ (rhs - matrix @ y)
        scale = np.abs(rhs).max() + np.abs(matrix @ np.abs(y)).max()
        if np.abs(rhs - matrix @ y).max() > SOFT_RESIDUAL_LIMIT * max(scale, 1e-300):
            raise _Fallback
        y /= self.colscale[:, None]
        rho, x = y[0::2].tolist(), y[1::2].tolist()
        return rho, [[a + b for a, b in zip(v, w, strict=True)]
                     for v, w in zip(values, x, strict=True)]

    def displacement_and_sum(self, shifts: np.ndarray, base: np.ndarray | None = None):
        rho, values = self._knots(np.asarray(shifts, dtype=float).tolist())
        starts, origins, lengths, coefs = self._pieces(rho, values)
        return evaluate(self.n, starts, origins, lengths, coefs, base, with_sum=True)


def closed_form(n: int, knots: np.ndarray, penalties=None, ends: str = "keep") -> ClosedForm:
    """The closed form for these knots: :class:`TinyClosedForm` for a few hard ones,
    :class:`TinySoftClosedForm` for a few soft ones."""
    if len(knots) <= TINY_KNOTS:
        if penalties is None:
            return TinyClosedForm(n, knots, ends)
        return TinySoftClosedForm(n, knots, penalties, ends)
    return ClosedForm(n, knots, penalties, ends)


def _group_basis(group: int) -> np.ndarray:
    """Rows ``1, t, t^2, t^3`` at ``t = group * r / BLOCK``, shape (BLOCK // group, 4).

    ``BLOCK`` and ``group`` are powers of two, so every entry is exact. Computed once.
    """
    basis = _BASES.get((BLOCK, group))
    if basis is None:
        t = np.arange(0, BLOCK, group) / BLOCK
        basis = np.empty((len(t), 4))
        basis[:, 0] = 1.0
        basis[:, 1] = t
        np.multiply(t, t, out=basis[:, 2])
        np.multiply(basis[:, 2], t, out=basis[:, 3])
        _BASES[(BLOCK, group)] = basis
    return basis


_BASES: dict[tuple[int, ...], np.ndarray] = {}


def _shifted(coefs, origins, lengths, lo):
    """The cubics ``coefs`` (R, 4, d) of the runs of :func:`evaluate` in the run's variable.

    Run ``r`` starts at sample ``lo[r]``; there ``u = (i - origin) / length
    = a + s t`` with ``t = (i - lo) / BLOCK``, and ``sum_p c_p u^p = sum_q q_q t^q``
    (a Taylor shift; ``a`` lies in [0, 1] and ``s t`` in [0, 1] on the run, so no
    term is much larger than the cubic's coefficients). Returns the transposed
    coefficients (R, d, 4), the left factor of each run's product.
    """
    a = ((lo - origins) / lengths)[:, None]
    s = (BLOCK / lengths)[:, None]
    c0, c1, c2, c3 = coefs[:, 0], coefs[:, 1], coefs[:, 2], coefs[:, 3]
    q = np.empty((len(coefs), coefs.shape[2], 4))
    q[:, :, 0] = c0 + a * (c1 + a * (c2 + a * c3))
    q[:, :, 1] = s * (c1 + a * (2.0 * c2 + 3.0 * a * c3))
    q[:, :, 2] = s * s * (c2 + 3.0 * a * c3)
    q[:, :, 3] = s * s * s * c3
    return q


def _expansion(group: int) -> np.ndarray:
    """The exact matrix (4, 4 * group) taking a run's shifted cubic to its right factors.

    Sample ``group * r + s`` of a run has ``t = tau + sigma``, ``tau = group * r /
    BLOCK``, ``sigma = s / BLOCK``; ``sum_j q_j (tau + sigma)^j = sum_p tau^p
    sum_{j >= p} C(j, p) sigma^(j - p) q_j``. Entry ``[j, p * group + s]`` is
    ``C(j, p) sigma_s^(j - p)``: powers of two times small integers, exact.
    Computed once per block and group size.
    """
    key = (BLOCK, group, 4)
    matrix = _BASES.get(key)
    if matrix is None:
        sigma = np.arange(group) / BLOCK
        matrix = np.zeros((4, 4, group))
        for j in range(4):
            for p in range(j + 1):
                matrix[j, p] = math.comb(j, p) * sigma ** (j - p)
        matrix = matrix.reshape(4, 4 * group)
        _BASES[key] = matrix
    return matrix


def _grouped(q, group: int) -> np.ndarray:
    """The shifted cubics ``q`` (R, d, 4) as right factors (R, 4, group * d).

    Expanding each sample's ``sum_q q_q (tau + sigma)^q`` in powers of ``tau``
    (:func:`_expansion`, one small product for every run) gives, per ``s`` and
    coordinate, the coefficients of the basis of :func:`_group_basis`: one row
    of a run's product is ``group`` consecutive samples (a product with
    ``group * d`` columns, which BLAS runs much faster than one with ``d``).
    """
    runs, d = q.shape[0], q.shape[1]
    m = (q.reshape(runs * d, 4) @ _expansion(group)).reshape(runs, d, 4, group)
    return np.ascontiguousarray(m.transpose(0, 2, 3, 1)).reshape(runs, 4, group * d)


def evaluate(n, starts, origins, lengths, coefs, base=None, *, with_sum=False):
    """``base + sum_p c_p u^p`` per stretch, ``u = (i - origin) / length``.

    Stretch ``j`` covers samples ``starts[j] <= i < starts[j + 1]`` (the last
    one to ``n``). Works in blocks of :data:`BLOCK` samples. A block that meets
    at most :data:`BLOCK_RUNS` stretches is written run by run, each run one
    ``(m / g, 4) @ (4, g d)`` product of the fixed basis of :func:`_group_basis`
    with its shifted cubic (:func:`_shifted`, :func:`_grouped`; ``g`` =
    :data:`GROUP` samples per row; split so that no product writes more than
    :data:`PRODUCT_VALUES` values; a run's whole products in one batched
    ``matmul`` call, about 0.1 ms less at n = 1e6 than a call each), into a
    scratch block that stays in cache
    (straight into the output without a reference); a block that meets more
    gathers per sample. One addition of the block's reference rows then writes
    its result. With ``with_sum``, also returns the sum of the result's values,
    added up block by block while each is in cache (a finite sum means finite
    values, without another pass over the result; a sum that overflows for huge
    finite values is cleared by the caller's element check). The block sums are
    ``einsum``'s (vectorised, several accumulators), not the pairwise
    ``add.reduce``: only their finiteness is used.

    Measured at n = 1e6, d = 3 (three knots; CPU time against a ``P + D`` pass in
    the same process): the products cost about 0.6 of that pass, the addition
    (the one pass that reads the reference from memory and the only write of the
    output) about 0.8, the sum about 0.2 (``add.reduce``: 0.3); every step is a
    separate numpy call, so these do not overlap. Measured and not kept: the
    addition and the sum per product (a third of a block) instead of per block,
    the sum over the reference's block before the products (both slower), blocks
    of 16384 to 262144 samples (65536 is the fastest), the sum as a maximum and
    a minimum, or as a BLAS dot product with zeros (OpenBLAS runs a dot product
    of a block's length on several threads: 10 to 40 times slower on a loaded
    host).
    """
    total = 0.0
    d = coefs.shape[2]
    out = np.empty((n, d))
    by_power = np.ascontiguousarray(coefs.transpose(1, 0, 2))
    if n <= min(BLOCK, PER_SAMPLE):  # one block: per sample, without the runs' set-up
        with np.errstate(over="ignore", invalid="ignore"):
            _gather(out, 0, n, starts, origins, lengths, by_power)
            if base is not None:
                out += base
            if with_sum:
                total = float(np.add.reduce(out, axis=None))
        return (out, total) if with_sum else out
    group = min(GROUP, BLOCK)
    runs, plan = _layout(n, starts, group, d)
    stretch = runs[:, 2]
    right = _grouped(_shifted(coefs[stretch], origins[stretch], lengths[stretch],
                              runs[:, 0].astype(float)), group)
    basis = _group_basis(group)
    width = group * d
    most = _rows_per_product(group, d)
    flat = out.reshape(-1)
    # With a reference, a block's products go to a scratch block (in cache from one
    # block to the next) and one addition writes the result, once.
    scratch = None if base is None else np.empty(BLOCK * d)
    add, einsum = np.add, np.einsum
    with np.errstate(over="ignore", invalid="ignore"):  # the sum tells
        for lo, hi, pieces in plan:
            if pieces is None:
                block = out[lo:hi]
                _gather(block, lo, hi, starts, origins, lengths, by_power)
                if base is not None:
                    block += base[lo:hi]
            else:
                target, shift = (flat, 0) if scratch is None else (scratch, lo * d)
                for r, i, row, stop, j in pieces:
                    # Rows row..stop of run r's product (samples i + group * row onwards).
                    a, b, e = (i + row * group) * d - shift, (i + stop * group) * d - shift, \
                        j * d - shift
                    if stop - row > most:  # whole products of `most` rows, one call
                        np.matmul(basis[row:stop].reshape(-1, most, 4), right[r],
                                  out=target[a:b].reshape(-1, most, width))
                    elif stop > row:
                        np.matmul(basis[row:stop], right[r],
                                  out=target[a:b].reshape(-1, width))
                    if e > b:
                        target[b:e] = (basis[stop] @ right[r])[:e - b]
                if scratch is not None:
                    add(base[lo:hi], scratch[:(hi - lo) * d].reshape(-1, d), out=out[lo:hi])
            if with_sum:  # one vectorised pass over the block in cache
                total += float(einsum("i->", flat[lo * d:hi * d]))
    return (out, total) if with_sum else out


def _runs(n: int, starts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The runs of samples inside one block and one stretch, for :func:`evaluate`.

    Returns ``runs`` (R, 3): start, stop and stretch of each run, and
    ``blocks`` (B, 3): each block's first sample and its runs
    ``runs[first:stop]``, ``first = stop = -1`` for a block of more than
    :data:`BLOCK_RUNS` stretches (evaluated per sample).
    """
    lo = np.arange(0, n, BLOCK)
    hi = np.minimum(lo + BLOCK, n)
    first = np.searchsorted(starts, lo, side="right") - 1
    count = np.searchsorted(starts, hi - 1, side="right") - first
    few = count <= BLOCK_RUNS
    count = np.where(few, count, 0)
    stop = np.cumsum(count)
    begin = stop - count
    owner = np.repeat(np.arange(len(lo)), count)
    stretch = first[owner] + np.arange(len(owner)) - begin[owner]
    ends = np.append(starts[1:], n)
    runs = np.stack([np.maximum(lo[owner], starts[stretch]),
                     np.minimum(hi[owner], ends[stretch]), stretch], axis=1)
    blocks = np.stack([lo, np.where(few, begin, -1), np.where(few, stop, -1)], axis=1)
    return runs, blocks


#: Paths of at most this many stretches lay out their blocks' runs in Python
#: numbers (:func:`_layout`): a few dozen numpy calls on tiny arrays cost more.
FEW_STRETCHES = 1024


def _layout(n: int, starts: np.ndarray, group: int, d: int):
    """The runs (R, 3) of :func:`_runs` and the products of :func:`_plan`, for
    :func:`evaluate`; for at most :data:`FEW_STRETCHES` stretches, by one walk over
    the blocks and stretches (the same runs and plan)."""
    if len(starts) > FEW_STRETCHES:
        runs, blocks = _runs(n, starts)
        return runs, _plan(n, runs, blocks, group, d)
    begins = starts.tolist()
    ends = begins[1:] + [n]
    count = len(begins)
    most = _rows_per_product(group, d)
    found: list[tuple[int, int, int]] = []
    plan: list[tuple[int, int, list | None]] = []
    first = 0
    for lo in range(0, n, BLOCK):
        hi = min(lo + BLOCK, n)
        while ends[first] <= lo:  # the stretch holding sample lo
            first += 1
        stop = first
        while stop < count and begins[stop] < hi:
            stop += 1
        if stop - first > BLOCK_RUNS:
            plan.append((lo, hi, None))
            continue
        pieces: list[tuple[int, int, int, int, int]] = []
        for k in range(first, stop):
            i, j, r = max(lo, begins[k]), min(hi, ends[k]), len(found)
            found.append((i, j, k))
            rows = (j - i) // group
            if rows <= most:  # one product (the common case, inline)
                pieces.append((r, i, 0, rows, j))
            else:
                _add_products(pieces, r, i, j, group, most)
        plan.append((lo, hi, pieces))
    return np.array(found, dtype=np.intp).reshape(-1, 3), plan


def _rows_per_product(group: int, d: int) -> int:
    """Rows of ``group`` samples in ``d`` dimensions per product of :func:`evaluate`: at
    most :data:`PRODUCT_VALUES` values (one row at least)."""
    return max(1, PRODUCT_VALUES // (group * d))


def _plan(n, runs, blocks, group, d):
    """``(lo, hi, pieces)`` per block of :func:`evaluate`, ``pieces`` None for a
    gathered block, else one ``(run, start, row, stop, end)`` per product: rows
    ``row..stop`` of the run's product (``group`` samples each, at most
    :data:`PRODUCT_VALUES` values, or a whole number of such products when there
    are more rows: :func:`evaluate` makes them in one batched call, each the same
    BLAS product as alone), and for the run's last product the samples after its
    whole rows up to ``end`` (else ``end`` is the samples' end of the rows).
    """
    bounds = runs[:, :2].tolist()
    most = _rows_per_product(group, d)
    plan: list[tuple[int, int, list | None]] = []
    for lo, first, stop in blocks.tolist():
        hi = min(lo + BLOCK, n)
        if first < 0:
            plan.append((lo, hi, None))
            continue
        pieces: list[tuple[int, int, int, int, int]] = []
        for r in range(first, stop):
            i, j = bounds[r]
            _add_products(pieces, r, i, j, group, most)
        plan.append((lo, hi, pieces))
    return plan


def _add_products(pieces: list[tuple[int, int, int, int, int]], r: int, i: int, j: int,
                  group: int, most: int) -> None:
    """The products of run ``r`` (samples ``i..j``) for :func:`_plan`'s ``pieces``: its
    whole products of ``most`` rows as one piece (one batched matmul call), then the
    rest."""
    rows = (j - i) // group
    last = (rows - 1) // most * most if rows else 0
    if last:
        pieces.append((r, i, 0, last, i + last * group))
    pieces.append((r, i, last, rows, j))


def _gather(block, lo, hi, starts, origins, lengths, by_power):
    """One block that meets a knot: each sample's cubic, by Horner's rule.

    ``by_power`` (4, S, d): the coefficients power by power. Every operand is
    gathered or repeated to the block's flat layout, so each step is one
    contiguous pass (no inner loops of length d).
    """
    d = block.shape[1]
    seg = np.searchsorted(starts, np.arange(lo, hi), side="right") - 1
    u = np.arange(lo, hi, dtype=float)
    u -= origins.take(seg)
    u /= lengths.take(seg)
    uu = np.repeat(u, d)
    flat = block.reshape(-1)
    np.multiply(by_power[3].take(seg, axis=0).reshape(-1), uu, out=flat)
    for p in (2, 1, 0):
        flat += by_power[p].take(seg, axis=0).reshape(-1)
        if p:
            flat *= uu


# ------------------------------------------------------- factor once, solve many


def _checked_system(points, indices, ends: str, method: str, checked: bool):
    """The reference and indices of a :class:`LaplaceSystem`, checked with its options."""
    if not checked:
        from laptraj.stages.base import check_problem

        pts = np.asarray(points, dtype=float)
        dummy = np.zeros((np.asarray(indices).size, pts.shape[1] if pts.ndim == 2 else 1))
        points, indices, _ = check_problem(pts, indices, dummy, "laplace")
    n = len(points)
    if ends not in ENDS:
        raise InputError(f"`ends` must be one of {', '.join(ENDS)}, got {ends!r}")
    if method not in METHODS:
        raise InputError(f"`method` must be one of {', '.join(METHODS)}, got {method!r}")
    if ends == "free" and len(indices) < 2 and n > 2:
        raise ConstraintError(
            "laplace with ends 'free' needs at least 2 constraints "
            f"(got {len(indices)}): one leaves the slope of the trajectory undetermined"
        )
    return points, indices


class LaplaceSystem:
    """Eq 14 for one reference and one constrained sample set: set up once, solve many.

    Everything that does not depend on the targets (the Laplacian, the knot
    system or the banded factorisation, and for small problems the ``(n, k)``
    response of the displacement to each constraint) is computed here;
    :meth:`solve` only forms the right-hand side.

    Parameters
    ----------
    points : array-like, shape (n, d)
        The (aligned) reference trajectory ``P``, n >= 2.
    indices : array-like of int, shape (k,)
        Constrained sample indices (unique, ``0 <= i < n``), k >= 1, in the
        order of the targets given to :meth:`solve`.
    hard, omega, weights, ends, constraint_weights
        As for :func:`laptraj.laplace`.
    method : {"auto", "closed", "reduced", "banded"}
        ``"auto"`` (default) uses the closed form for uniform weights and
        n >= 3, the reduction to the constrained samples
        (:class:`laptraj.solvers.banded.ReducedLaplace`) for scale-dependent
        weights with ``ends="keep"`` and at least 3 free samples, and the
        banded augmented solve otherwise (or when the closed form's or the
        reduction's soft knot system is not accurate enough); ``"closed"``
        and ``"reduced"`` refuse problems they cannot take; ``"banded"``
        always uses the banded augmented solve.
    refine_from : int
        Banded systems of at least this many unknowns get one step of
        iterative refinement (default :data:`laptraj.solvers.banded.REFINE_FROM`).
    response : bool
        Precompute the ``(n, k)`` response of the closed form to each
        constraint when it is small (n * k <= :data:`RESPONSE_LIMIT`, k <=
        :data:`RESPONSE_KNOTS`), so that a solve is one ``(n, k) @ (k, d)``
        product (default); ``False`` for a single solve.

    Attributes
    ----------
    path : str
        The solver used: ``"closed form"``, ``"reduced + refinement"``,
        ``"banded"`` or ``"banded + refinement"``.
    unknowns : int
        Size of the system it solves (k or 2k knot unknowns for the closed
        form, k for the reduction, 2n or 2n + k for the banded solve).
    """

    def __init__(self, points, indices, *, hard: bool = True, omega: float = 1.0,
                 weights: str = "uniform", ends: str = "keep", constraint_weights=None,
                 method: str = "auto", refine_from: int = REFINE_FROM,
                 response: bool = True, _checked: bool | str = False):
        points, indices = _checked_system(points, indices, ends, method, bool(_checked))
        # _checked="shape": the values of ``points`` are not checked yet. The closed
        # form's result is finite exactly when they are, so its own finiteness
        # check covers them (no pass over the input); other paths check first.
        self._finite = _checked != "shape"
        penalties = _penalties(hard, omega, constraint_weights, len(indices))
        self.weights = weights
        self._coefficients: tuple[np.ndarray, np.ndarray] | None = None
        self.order = np.argsort(indices)
        self.indices = indices
        self.knots = indices[self.order]
        self.points = points
        self.hard = hard
        self.ends = ends
        self._rows: np.ndarray | None = None
        self.refine_from = refine_from
        self.penalties = None if penalties is None else penalties[self.order]
        self._closed: ClosedForm | None = None
        self._banded: BandedLaplace | ReducedLaplace | None = None
        self.response: np.ndarray | None = None
        self._try_closed(method, response)
        if self._closed is None:
            self._require_finite()
        self._try_reduced(method)
        if self._closed is None and self._banded is None:
            self._banded = BandedLaplace(*self.coefficients, self.knots, self.penalties, ends,
                                         refine_from=refine_from)
        self._describe()

    def _try_closed(self, method: str, response: bool) -> None:
        """The closed form, when the method allows it and its knot system is accurate."""
        n, k = len(self.points), len(self.indices)
        can_close = self.weights == "uniform" and n >= 3
        if method == "closed" and not can_close:
            raise InputError("the closed form needs uniform weights and n >= 3")
        if method in ("auto", "closed") and can_close:
            try:
                self._closed = closed_form(n, self.knots, self.penalties, self.ends)
                if response and k <= RESPONSE_KNOTS and n * k <= RESPONSE_LIMIT:
                    self.response = self._closed.displacement(np.eye(k))
            except _Fallback:
                if method == "closed":
                    raise SolverError("the closed form's knot system is too ill-conditioned "
                                      "for these soft weights") from None
                self._closed = None

    def _try_reduced(self, method: str) -> None:
        """The reduction to the constrained samples, when chosen and accurate."""
        n = len(self.points)
        can_reduce = self.ends == "keep" and n - len(self.indices) >= 3
        if method == "reduced" and not can_reduce:
            raise InputError("the reduced solve needs ends 'keep' and at least 3 free samples")
        if self._closed is None and can_reduce and (
                method == "reduced" or (method == "auto" and self.weights == "scale")):
            try:
                edges = edge_weights(self.points, self.weights)
                self._coefficients = coefficients_from_edges(n, edges)
                self._banded = ReducedLaplace(*self._coefficients, edges, self.knots,
                                              self.penalties)
            except ValueError:
                if method == "reduced":
                    raise SolverError("the reduced knot system is too ill-conditioned for "
                                      "these soft weights") from None

    def _describe(self):
        if self._closed is not None:
            self.path, self.unknowns = "closed form", self._closed.size
        else:
            assert self._banded is not None
            name = "reduced" if isinstance(self._banded, ReducedLaplace) else "banded"
            self.path = f"{name} + refinement" if self._banded.refined else name
            self.unknowns = self._banded.size

    @property
    def rows(self) -> np.ndarray:
        """The rows of eq 3 that take part (:func:`laptraj.solvers.banded.row_mask`),
        formed when first asked for (an n-sample mask the solve does not need)."""
        if self._rows is None:
            self._rows = row_mask(len(self.points), self.ends)
        return self._rows

    @property
    def coefficients(self) -> tuple[np.ndarray, np.ndarray]:
        """The Laplacian coefficients ``a, b`` (see :func:`laplacian_coefficients`)."""
        if self._coefficients is None:
            self._coefficients = laplacian_coefficients(self.points, self.weights)
        return self._coefficients

    def displacement(self, shifts) -> np.ndarray:
        """The displacement ``D = P' - P`` (n, d) for shifts ``targets - P[indices]``.

        The coefficients do not depend on the reference beyond its Laplacian,
        which a similarity transform leaves unchanged: the same system serves
        every aligned copy of the reference.
        """
        shifts = np.asarray(shifts, dtype=float)[self.order]
        if self.response is not None:
            return self.response @ shifts
        if self._closed is not None:
            try:
                return self._closed.displacement(shifts)
            except _Fallback:
                pass
        return self._banded_solve(shifts)

    def _require_finite(self) -> None:
        """Check the reference's values (InputError naming the row), once."""
        if not self._finite:
            check_points(self.points)
            self._finite = True

    def _banded_solve(self, shifts):
        self._require_finite()
        if self._banded is None:
            self._banded = BandedLaplace(*self.coefficients, self.knots, self.penalties,
                                         self.ends, refine_from=self.refine_from)
            self._closed = None
            self.response = None
            self._describe()
        return self._banded.solve(shifts)

    def solve(self, targets) -> np.ndarray:
        """The edited trajectory ``P'`` (n, d) for targets (k, d) in the order of ``indices``."""
        targets = check_targets(targets, len(self.indices), self.points.shape[1])
        points = self.points
        with np.errstate(over="ignore", invalid="ignore"):  # reported below as one error
            shifts = targets - points[self.indices]
        total = None
        if self.response is not None:
            with np.errstate(over="ignore", invalid="ignore"):
                result = points + self.response @ shifts[self.order]
        elif self._closed is not None:
            try:
                # A non-finite value (unchecked input, or an overflow near the float
                # limit) is reported below as one error, without numpy's warnings.
                with np.errstate(all="ignore"):
                    result, total = self._closed.displacement_and_sum(shifts[self.order],
                                                                      base=points)
            except _Fallback:
                result = points + self._banded_solve(shifts[self.order])
        else:
            result = points + self._banded_solve(shifts[self.order])
        if self.hard:
            result[self.indices] = targets  # finite (checked) values
        # A sum is one pass without a temporary (the closed form's comes with its
        # evaluation); it can overflow only for huge finite values, which the
        # element check then clears.
        if total is None:
            with np.errstate(over="ignore", invalid="ignore"):
                total = np.add.reduce(result, axis=None)
        if not np.isfinite(total) and not np.isfinite(result).all():
            self._require_finite()
            raise SolverError("the Laplacian solve produced non-finite values")
        return result

    def objective(self, result, targets) -> float:
        """Eq 14's objective at ``result`` (n, d) for ``targets`` (k, d).

        ``||L P' - Delta||^2`` over the rows in use, plus for soft constraints
        ``sum_c (omega w_c)^2 |p'_c - c|^2``.
        """
        result = np.asarray(result, dtype=float)
        a, b = self.coefficients
        n = len(result)
        value = 0.0
        for lo in range(0, n, FIGURE_ROWS):  # in blocks: temporaries of one block only
            hi = min(n, lo + FIGURE_ROWS)
            first, last = max(lo - 1, 0), min(hi + 1, n)
            d = result[first:last] - self.points[first:last]
            lx = d[lo - first:hi - first].copy()
            start = max(lo, 1)
            lx[start - lo:] -= a[start:hi, None] * d[start - 1 - first:hi - 1 - first]
            top = min(hi, n - 1)
            lx[:top - lo] -= b[lo:top, None] * d[lo + 1 - first:top + 1 - first]
            value += float(np.sum(lx[self.rows[lo:hi]] ** 2))
        if self.penalties is not None:
            miss = np.asarray(result, dtype=float)[self.knots] - np.asarray(targets)[self.order]
            value += float(np.sum((self.penalties[:, None] * miss) ** 2))
        return value


#: Rows per block of the report figures (:meth:`LaplaceSystem.objective`).
FIGURE_ROWS = 1 << 16


def _penalties(hard, omega, constraint_weights, k):
    """Soft-row weights ``omega * w_c`` (None for hard constraints), checked."""
    if not hard and not (np.isfinite(omega) and omega > 0):
        raise InputError(f"`omega` must be a positive finite number, got {omega!r}")
    if hard:  # the weights act only on soft rows: their count is checked, not their values
        if constraint_weights is not None and np.size(constraint_weights) != k:
            raise InputError(f"Expected {k} constraint weights, got {np.size(constraint_weights)}")
        return None
    penalties = omega * check_constraint_weights(constraint_weights, k)
    if penalties.min() < 1e-100 or penalties.max() > 1e100:
        raise InputError("soft constraint weights (omega times weight) must lie between "
                         f"1e-100 and 1e100, got {penalties.min():g} to {penalties.max():g}")
    return penalties
