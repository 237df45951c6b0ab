"""Laplacian editing (eq 14) on a closed path with position constraints only: a direct solve.

On a loop (``closed: true``) row ``i`` of the cycle Laplacian is ``D_i -
a_i D_{i-1} - b_i D_{i+1}`` with indices mod n, so the scaled augmented
system of :mod:`laptraj.solvers.banded` (Bjorck)::

    [ alpha*I   L ] [s]   [0]
    [ L^T       0 ] [x] = [0]     (x_c = shift_c at hard samples; soft rows add q_c)

couples samples ``n-1`` and ``0``. Ordering the samples ``0, n-1, 1, n-2, 2,
...`` (each next to the one opposite it, as in
:mod:`laptraj.solvers.arap.cyclic`) puts every cyclic neighbour within two
places, so the system is an ordinary band again (upper and lower bandwidth 5
with hard constraints, 8 with soft ones) and is factorized once by LAPACK's
banded LU with partial pivoting (``dgbtrf``) for all ``d`` coordinates at
once, followed by one step of iterative refinement: O(n) time and memory, any
weights (uniform or scale-dependent), no convex solver. Soft rows use the
same ``q_c`` unknowns as the open path (weights up to 1e9 stay accurate).

With at most :data:`REDUCED_KNOTS` constrained samples (and 3 free ones) the
loop is instead cut at its first constrained sample and reduced to the
constrained samples as the open path is (:class:`CyclicReducedLaplace`): the
free samples form stretches between constrained ones, the last one wrapping
around to the first, so the same tridiagonal solves apply and only the knot
system (dense, k unknowns) couples the ends. About the open path's time
instead of a banded LU of 2n unknowns with bandwidth 5 (:func:`loop_solver`
chooses).
"""

from __future__ import annotations

import numpy as np

from laptraj.errors import SolverError
from laptraj.solvers.banded import (
    PIVOT_LIMIT,
    SOFT_RATIO_LIMIT,
    ReducedLaplace,
    interleaved_order,
)
from laptraj.solvers.lapack import lapack as _lapack

#: Loops with at most this many constrained samples (and at least 3 free ones)
#: are reduced to them (:class:`CyclicReducedLaplace`, a dense knot system);
#: others take the banded solve (:class:`CyclicBandedLaplace`).
REDUCED_KNOTS = 64


def loop_edges(points: np.ndarray, weights: str) -> np.ndarray:
    """The umbrella weights ``w_{i,i+1}`` of a loop's n edges (``w_{n-1,0}`` last).

    1 for uniform weights, ``1 / l`` for scale-dependent ones (the lengths of
    ``laptraj.solvers.constrained.coefficients``, short segments counted as
    :data:`laptraj.solvers.laplace.MIN_SEGMENT_FRACTION` of the loop).
    """
    from laptraj.solvers.laplace import MIN_SEGMENT_FRACTION

    n = len(points)
    if weights != "scale":
        return np.ones(n)
    lengths = np.linalg.norm(np.roll(points, -1, axis=0) - points, axis=1)
    total = lengths.sum()
    if not total > 0:
        return np.ones(n)
    return 1.0 / np.maximum(lengths, MIN_SEGMENT_FRACTION * total)


def loop_solver(a, b, edges, indices, penalties=None):
    """The factor-once solve of eq 14 on a loop: the reduction when it applies.

    ``edges`` (n,): the umbrella weights ``w_{i,i+1}`` (``w_{n-1,0}`` last) that
    ``a, b`` come from. The reduction is used for at most
    :data:`REDUCED_KNOTS` constrained samples with at least 3 free ones, when its
    knot system is well conditioned; the banded solve otherwise.
    """
    n, k = len(a), len(indices)
    if 1 <= k <= REDUCED_KNOTS and n - k >= 3:
        try:
            return CyclicReducedLaplace(a, b, edges, indices, penalties)
        except ValueError:
            pass
    return CyclicBandedLaplace(a, b, indices, penalties)


def _alpha(n: int, indices: np.ndarray) -> float:
    """Estimate of the smallest singular value of the constrained cycle Laplacian.

    The longest stretch between constrained samples around the loop (the
    wrapping one included) behaves like a second difference with fixed ends
    over g samples, smallest singular value about ``pi^2 / (2 g^2)``.
    """
    wrap = n - int(indices[-1]) + int(indices[0])
    g = max(float(np.max(np.diff(indices), initial=1)), float(wrap), 1.0)
    return min(1.0, 0.5 * np.pi**2 / g**2)


def _slots(n: int, constrained: np.ndarray, soft: bool):
    """The slots of ``s_i`` and ``x_i`` (per sample) in the interleaved order, and the size.

    A soft constrained sample has a third unknown ``q_c`` after its ``x_c``.
    """
    order = interleaved_order(n)
    place = np.argsort(order)  # sample -> its place in the order
    extra = constrained if soft else np.zeros(n, dtype=np.intp)
    width = 2 + extra[order]  # unknowns per place
    first = np.concatenate(([0], np.cumsum(width)[:-1]))[place]  # per sample
    return first, first + 1, int(width.sum())


def _entries(a, b, indices, penalties, alpha: float, constrained, sr, sx):
    """The system's entries ``(rows, cols, values)`` and the slots of the shifts."""
    n = len(a)
    i = np.arange(n)
    prev, nxt = (i - 1) % n, (i + 1) % n
    rows_, cols_, vals = [], [], []

    def put(r, c, v):
        rows_.append(r)
        cols_.append(c)
        vals.append(np.broadcast_to(np.asarray(v, dtype=float), np.shape(r)))

    # Row equations: alpha s_i + x_i - a_i x_{i-1} - b_i x_{i+1} = 0.
    put(sr, sr, alpha)
    put(sr, sx, 1.0)
    put(sr, sx[prev], -a)
    put(sr, sx[nxt], -b)
    # Column equations (L^T s)_j = s_j - b_{j-1} s_{j-1} - a_{j+1} s_{j+1}.
    if penalties is None:
        free = np.flatnonzero(constrained == 0)
        put(sx[free], sr[free], 1.0)
        put(sx[free], sr[prev[free]], -b[prev[free]])
        put(sx[free], sr[nxt[free]], -a[nxt[free]])
        put(sx[indices], sx[indices], 1.0)  # x_c = shift_c
        shift_slot = sx[indices]
    else:
        put(sx, sr, 1.0)
        put(sx, sr[prev], -b[prev])
        put(sx, sr[nxt], -a[nxt])
        # Soft rows: (alpha / w^2) q_c + x_c = shift_c, q_c in column c.
        sq = sx[indices] + 1
        put(sq, sq, alpha / penalties / penalties)
        put(sq, sx[indices], 1.0)
        put(sx[indices], sq, 1.0)
        shift_slot = sq
    return np.concatenate(rows_), np.concatenate(cols_), np.concatenate(vals), shift_slot


class CyclicBandedLaplace:
    """Factor-once solve of eq 14 on a loop of n >= 3 samples.

    Parameters
    ----------
    a, b : ndarray, shape (n,)
        Cycle Laplacian coefficients (``laptraj.solvers.constrained.coefficients``
        with ``closed=True``).
    indices : ndarray of int, shape (k,), k >= 1
        Sorted unique constrained samples.
    penalties : ndarray, shape (k,), optional
        Soft-row weights ``omega * w_c``; ``None`` for hard constraints.
    """

    def __init__(self, a, b, indices, penalties=None):
        n = len(a)
        self.n, self.indices, self.penalties = n, indices, penalties
        self.trivial = penalties is None and len(indices) == n
        if self.trivial:
            return
        alpha = _alpha(n, indices)
        if penalties is not None:
            alpha = min(alpha, float(np.min(penalties)))
        constrained = np.zeros(n, dtype=np.intp)
        constrained[indices] = 1
        sr, sx, size = _slots(n, constrained, penalties is not None)
        r, c, vals, self.shift_slot = _entries(a, b, indices, penalties, alpha, constrained,
                                               sr, sx)
        self._factor(r, c, vals, size)
        self.x_slot = sx

    def _factor(self, r, c, vals, size: int) -> None:
        """Store the matrix of the entries ``(r, c, vals)`` as a band and factor it (LU)."""
        lapack = _lapack()

        offsets = r - c  # every (row, column) pair occurs once
        kl, ku = int(max(offsets.max(), 0)), int(max(-offsets.min(), 0))
        band = np.zeros((kl + ku + 1, size))  # band[ku + i - j, j] = K[i, j]
        band[ku + offsets, c] = vals
        ab = np.zeros((2 * kl + ku + 1, size), order="F")
        ab[kl:] = band
        lu, piv, info = lapack.dgbtrf(ab, kl, ku, overwrite_ab=True)
        if info != 0:
            raise SolverError("the loop's Laplacian system is singular: the constraints do "
                              "not fix the trajectory")
        self.band, self.lu, self.piv, self.kl, self.ku, self.size = band, lu, piv, kl, ku, size

    def _matvec(self, y: np.ndarray) -> np.ndarray:
        """The system matrix times ``y`` (size, d), diagonal by diagonal."""
        size, ku = self.size, self.ku
        out = np.zeros_like(y)
        for o in range(self.kl + ku + 1):
            off = o - ku  # row = column + off
            lo, hi = max(0, -off), min(size, size - off)
            if hi > lo:
                out[lo + off:hi + off] += self.band[o, lo:hi, None] * y[lo:hi]
        return out

    def solve(self, shifts: np.ndarray) -> np.ndarray:
        """The displacement ``D`` (n, d) for constraint shifts (k, d), in sorted order."""
        lapack = _lapack()

        shifts = np.asarray(shifts, dtype=float)
        if self.trivial:
            return shifts.copy()
        rhs = np.zeros((self.size, shifts.shape[1]), order="F")
        rhs[self.shift_slot] = shifts
        y, info = lapack.dgbtrs(self.lu, self.kl, self.ku, rhs, self.piv)
        residual = rhs - self._matvec(y)
        dy, info = lapack.dgbtrs(self.lu, self.kl, self.ku, residual, self.piv,
                                 overwrite_b=True)
        y += dy
        return y[self.x_slot]


class CyclicReducedLaplace:
    """Eq 14 on a loop reduced to its k constrained samples (position constraints).

    The loop is cut at its first constrained sample ``c_0``: in the order
    ``c_0, c_0 + 1, ..., c_0 - 1`` every free sample lies on a stretch between two
    constrained ones (the last stretch ends next to ``c_0`` again), so the
    reduction of :class:`laptraj.solvers.banded.ReducedLaplace` applies with the
    wrapping edge and rows added (:class:`_LoopReduction`); its knot system is
    cyclic and small, assembled dense. O(n) time and memory.

    Raises
    ------
    ValueError
        The knot system is ill conditioned, or soft weights too weak for it.
    """

    def __init__(self, a, b, edges, indices, penalties=None):
        n = len(a)
        self.n, self.indices, self.trivial = n, indices, False
        self.start = int(indices[0])
        turn = -self.start
        self._reduced = _LoopReduction(np.roll(a, turn), np.roll(b, turn), np.roll(edges, turn),
                                       indices - self.start, penalties)
        self.refined, self.size = self._reduced.refined, self._reduced.size

    def solve(self, shifts: np.ndarray) -> np.ndarray:
        """The displacement ``D`` (n, d) for constraint shifts (k, d), in sorted order."""
        moved = self._reduced.solve(np.asarray(shifts, dtype=float))
        return np.roll(moved, self.start, axis=0)


class _LoopReduction(ReducedLaplace):
    """:class:`ReducedLaplace` on a loop cut at a constrained sample (sample 0).

    ``edges`` has n entries (the last from n - 1 to 0), row 0 has the term
    ``-a_0 D_{n-1}`` and row n - 1 the term ``-b_{n-1} D_0``. ``M M^T`` and ``G``
    couple the first and last constrained samples through the wrapping stretch,
    so the knot system is assembled and factored dense (k is small).
    """

    cyclic = True

    def _knot_band(self):
        """``S = I + M M^T`` (k, k) dense and its diagonal; sets ``G`` (dense, ``_dense_g``)."""
        (tl, tr, bl_, br_), (s_left, s_right, cross), g_terms = self._stretch_terms()
        S = np.eye(self.k)
        np.add.at(S, (tr, tr), s_right)
        np.add.at(S, (tl, tl), s_left)
        np.add.at(S, (bl_, br_), cross)
        np.add.at(S, (br_, bl_), cross)
        self._lkk = self._lkk_matrix()
        G = self._lkk.copy()
        g_left, g_right, g_lower, g_upper = g_terms
        np.add.at(G, (tr, tr), g_right)
        np.add.at(G, (tl, tl), g_left)
        np.add.at(G, (br_, bl_), g_lower)
        np.add.at(G, (bl_, br_), g_upper)
        self._dense_g = G
        return S, np.diag(S).copy()

    def _lkk_matrix(self):
        """``L_KK`` (k, k): neighbouring constrained samples, across the cut too."""
        n, k, indices = self.n, self.k, self.indices
        slot = np.full(n, -1)
        slot[indices] = np.arange(k)
        lkk = np.eye(k)
        rows = np.arange(k)
        for step, coef in ((-1, self.a), (1, self.b)):
            other = slot[(indices + step) % n]
            near = other >= 0
            np.add.at(lkk, (rows[near], other[near]), -coef[indices[near]])
        return lkk

    def _add_soft_rows(self, band, s_diag, penalties) -> None:
        """``G W^-2 G^T`` added to the dense knot matrix, in place."""
        with np.errstate(over="ignore", invalid="ignore"):
            h = self._dense_g / penalties
            hh = h @ h.T
            ratio = float(np.max(np.diag(hh) / s_diag))
        if not ratio <= SOFT_RATIO_LIMIT:
            raise ValueError("soft weights too weak for the reduced system")
        band += hh
        self.w2 = (penalties**2)[:, None]

    def _factor_knots(self, band) -> None:
        """Equilibrate the knot matrix to a unit diagonal and factor it (Cholesky)."""
        scale = 1.0 / np.sqrt(np.diag(band))
        band *= scale[:, None] * scale
        self._scale = scale[:, None]
        cho, info = _lapack().dpotrf(band, lower=1)
        if info != 0 or not float(np.min(np.diag(cho))) ** 2 >= PIVOT_LIMIT:
            raise ValueError("ill-conditioned knot system")
        self._cho = cho

    def _knot_solve(self, rhs):
        x, _ = _lapack().dpotrs(self._cho, self._scale * rhs, lower=1)
        return self._scale * x

    def _l_kk(self, v):
        return self._lkk @ v

    def _g(self, v, transpose=False):
        return (self._dense_g.T if transpose else self._dense_g) @ v

    def _residuals(self, out, r):
        """:meth:`ReducedLaplace._residuals` with the wrapping terms of rows and
        columns 0 and n - 1."""
        row, col = super()._residuals(out, r)
        a, b, n = self.a, self.b, self.n
        for j in range(out.shape[1]):
            x, s = out[:, j], r[:, j]
            row[0, j] = x[0] - a[0] * x[n - 1] - b[0] * x[1] - s[0]
            row[n - 1, j] = x[n - 1] - a[n - 1] * x[n - 2] - b[n - 1] * x[0] - s[n - 1]
            col[0, j] = -s[0] + a[1] * s[1] + b[n - 1] * s[n - 1]
            col[n - 1, j] = -s[n - 1] + a[0] * s[0] + b[n - 2] * s[n - 2]
        return row, col
