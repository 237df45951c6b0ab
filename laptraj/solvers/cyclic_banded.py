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
"""

from __future__ import annotations

import numpy as np

from laptraj.errors import SolverError
from laptraj.solvers.banded import interleaved_order
from laptraj.solvers.lapack import lapack as _lapack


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
