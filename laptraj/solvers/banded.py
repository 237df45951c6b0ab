"""Banded augmented solve of the Laplacian editing problem (eq 14), any weights.

The displacement ``D = P' - P`` minimises ``||L D||^2`` (plus the soft rows of
eq 14). The normal equations would square the condition number of ``L``
(which grows like ``n^2``); instead the scaled augmented system (Bjorck)::

    [ alpha*I   A ] [s]   [b]
    [ A^T       0 ] [x] = [0]

is ordered sample by sample, which makes it banded (bandwidth 3, or 4 with
soft rows), and factorized once by LAPACK's banded LU with partial pivoting
(``dgbtrf``) for all ``d`` coordinates at once: O(n) time and memory, with an
error of the order of ``eps * cond(A)``. Systems of at least
``refine_from`` unknowns get one step of iterative refinement with the same
factors. ``alpha`` is set near the smallest singular value of ``A``, which
keeps the augmented matrix as well conditioned as ``A`` itself.

:class:`BandedLaplace` factorizes once; :meth:`BandedLaplace.solve` takes the
constraint shifts (targets minus reference) and can be called many times.
scipy is imported only when a system is built.
"""

from __future__ import annotations

import numpy as np

from laptraj.errors import SolverError

#: Systems of at least this many unknowns (two per sample) get one step of
#: iterative refinement. Below it the plain solve is already within about
#: 1e-10 of the exact optimum; above it refinement brings n = 1e6 from about
#: 1e-7 to 1e-11 (measured against the exact references of the tests).
REFINE_FROM = 400_000


def row_mask(n: int, ends: str) -> np.ndarray:
    """Rows of eq 3 that take part: all, or all but the two endpoint rows."""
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


def _apply_l(a, b, x):
    """``L x`` for the path Laplacian with coefficients ``a, b`` (eq 3)."""
    lx = x.copy()
    lx[1:] -= a[1:, None] * x[:-1]
    lx[:-1] -= b[:-1, None] * x[1:]
    return lx


def _apply_lt(a, b, s):
    """``L^T s``."""
    lts = s.copy()
    lts[:-1] -= a[1:, None] * s[1:]
    lts[1:] -= b[:-1, None] * s[:-1]
    return lts


class BandedLaplace:
    """Factor-once banded solve of eq 14 for given Laplacian rows and constraints.

    Parameters
    ----------
    a, b : ndarray, shape (n,)
        Laplacian coefficients (see :func:`laptraj.laplacian_coefficients`).
    indices : ndarray of int, shape (k,)
        Sorted unique constrained samples.
    penalties : ndarray, shape (k,), optional
        Soft-row weights ``omega * w_c``; ``None`` for hard constraints.
    ends : {"keep", "free"}
    refine_from : int
        Systems of at least this many unknowns get one refinement step.
    """

    def __init__(self, a, b, indices, penalties=None, ends="keep", *,
                 refine_from: int = REFINE_FROM):
        self.a, self.b = a, b
        self.indices = indices
        self.penalties = penalties
        self.rows = row_mask(len(a), ends)
        self.refine_from = refine_from
        n = len(a)
        self.n = n
        self.trivial = penalties is None and len(indices) == n
        if self.trivial:
            self.refined = False
            self.size = 0
            return
        if penalties is None:
            self._build_hard()
        else:
            self._build_soft()
        self._factor()
        self.refined = self.size >= refine_from

    # ------------------------------------------------------------ assembly

    def _build_hard(self):
        a, b, rows, indices = self.a, self.b, self.rows, self.indices
        n = self.n
        fixed = np.zeros(n, dtype=bool)
        fixed[indices] = True
        alpha = _alpha(n, indices)
        free = ~fixed
        self.fixed = fixed
        self.alpha = alpha
        # Unknowns, sample by sample: s_j (scaled residual of row j) at 2j, x_j at
        # 2j + 1. The band is filled diagonal by diagonal; ab[kl + ku + i - j, j]
        # holds K[i, j] (LAPACK's layout, with kl rows of room for pivoting fill).
        kl = ku = 3
        N = 2 * n
        ab = np.zeros((2 * kl + ku + 1, N), order="F")

        def diag(offset):
            return ab[kl + ku + offset]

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
        self.ab, self.kl, self.ku, self.size = ab, kl, ku, N
        self.x_slot = np.arange(1, N, 2)
        self.shift_slot = 2 * indices + 1

    def _build_soft(self):
        a, b, rows, indices, penalties = self.a, self.b, self.rows, self.indices, self.penalties
        n = self.n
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
        q_diag = alpha / penalties / penalties
        entries.append((sq, sq, q_diag))
        entries.append((sq, sx[indices], np.ones(len(indices))))
        entries.append((sx[indices], sq, np.ones(len(indices))))
        offsets = [r - c for r, c, _ in entries]
        kl = int(max(max(o.max(initial=0) for o in offsets), 0))
        ku = int(max(-min(o.min(initial=0) for o in offsets), 0))
        ab = np.zeros((2 * kl + ku + 1, N), order="F")
        for (_, c, v), o in zip(entries, offsets, strict=True):
            ab[kl + ku + o, c] = v
        self.ab, self.kl, self.ku, self.size = ab, kl, ku, N
        self.slots = (sr, sx, sq)
        self.diag_s = np.where(rows, alpha, 1.0)[:, None]
        self.q_diag = q_diag[:, None]
        self.x_slot = sx
        self.shift_slot = sq

    def _factor(self):
        from scipy.linalg import lapack

        lu, piv, info = lapack.dgbtrf(self.ab, self.kl, self.ku, overwrite_ab=True)
        del self.ab
        if info != 0:
            raise SolverError(
                "the Laplacian system is singular: the constraints do not fix the trajectory"
            )
        self.lu, self.piv = lu, piv

    # --------------------------------------------------------------- solve

    def _matvec(self, v):
        """The system matrix times ``v`` (for the refinement residual)."""
        a, b, rows = self.a, self.b, self.rows
        out = np.empty_like(v)
        if self.penalties is None:
            s, x = v[0::2], v[1::2]
            lx = _apply_l(a, b, x)
            out[0::2] = np.where(rows, self.alpha, 1.0)[:, None] * s + rows[:, None] * lx
            lts = _apply_lt(a, b, np.where(rows[:, None], s, 0.0))
            out[1::2] = np.where(self.fixed[:, None], x, lts)
            return out
        sr, sx, sq = self.slots
        s, x, q = v[sr], v[sx], v[sq]
        out[sr] = self.diag_s * s + rows[:, None] * _apply_l(a, b, x)
        lts = _apply_lt(a, b, np.where(rows[:, None], s, 0.0))
        lts[self.indices] += q
        out[sx] = lts
        out[sq] = self.q_diag * q + x[self.indices]
        return out

    def solve(self, shifts: np.ndarray) -> np.ndarray:
        """The displacement ``D`` (n, d) for constraint shifts (k, d), in sorted order."""
        from scipy.linalg import lapack

        if self.trivial:
            return np.array(shifts, dtype=float)
        rhs = np.zeros((self.size, shifts.shape[1]), order="F")
        rhs[self.shift_slot] = shifts
        x, info = lapack.dgbtrs(self.lu, self.kl, self.ku, rhs, self.piv)
        if self.refined:
            residual = rhs - self._matvec(x)
            del rhs
            dx, info = lapack.dgbtrs(self.lu, self.kl, self.ku, residual, self.piv,
                                     overwrite_b=True)
            x += dx
            del dx, residual
        return x[self.x_slot]
