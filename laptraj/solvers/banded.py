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
from laptraj.solvers.lapack import lapack as _lapack


def interleaved_order(n: int) -> np.ndarray:
    """The order ``0, n-1, 1, n-2, 2, ...`` of the n samples of a loop.

    It puts every sample next to its cyclic neighbours, so a cycle's
    matrices (the Laplacian's, ARAP's normal equations) become ordinary bands.
    """
    order = np.empty(n, dtype=np.intp)
    half = (n + 1) // 2
    order[0::2] = np.arange(half)
    order[1::2] = n - 1 - np.arange(n - half)
    return order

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


def _laplacian_entries(a, b, rows, alpha: float, sr, sx) -> list:
    """The entries ``(rows, cols, values)`` of the kept Laplacian rows and their columns.

    ``sr``, ``sx``: the slots of ``s_j`` and ``x_j``; a dropped row is ``s_j = 0``.
    """
    n = len(a)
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
    return entries


def _lapack_band(entries, N: int):
    """The entries in LAPACK's band layout (room for pivoting fill); ``(ab, kl, ku)``."""
    offsets = [r - c for r, c, _ in entries]
    kl = int(max(max(o.max(initial=0) for o in offsets), 0))
    ku = int(max(-min(o.min(initial=0) for o in offsets), 0))
    ab = np.zeros((2 * kl + ku + 1, N), order="F")
    for (_, c, v), o in zip(entries, offsets, strict=True):
        ab[kl + ku + o, c] = v
    return ab, kl, ku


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
        entries = _laplacian_entries(a, b, rows, alpha, sr, sx)
        # Soft rows w_c (x_c - shift_c), with the scaled residual written as
        # q_c = w_c * (their s): (alpha / w_c^2) q_c + x_c = shift_c, and q_c in
        # column c. The same system, scaled so that large weights tend smoothly to
        # a Lagrange multiplier for a hard constraint instead of swamping the
        # pivots (a weight of 1e9 stays accurate).
        q_diag = alpha / penalties / penalties
        entries.append((sq, sq, q_diag))
        entries.append((sq, sx[indices], np.ones(len(indices))))
        entries.append((sx[indices], sq, np.ones(len(indices))))
        ab, kl, ku = _lapack_band(entries, N)
        self.ab, self.kl, self.ku, self.size = ab, kl, ku, N
        self.slots = (sr, sx, sq)
        self.diag_s = np.where(rows, alpha, 1.0)[:, None]
        self.q_diag = q_diag[:, None]
        self.x_slot = sx
        self.shift_slot = sq

    def _factor(self):
        lapack = _lapack()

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
        lapack = _lapack()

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


# ------------------------------------------------- reduction to the constrained samples

#: Soft weights so weak that ``G W^-2 G^T`` outweighs ``S`` by more than this
#: (the translation mode of the knot system is then fixed only by the weights)
#: leave the reduced solve to the augmented one.
SOFT_RATIO_LIMIT = 1e4


class ReducedLaplace:
    """Eq 14 with ``ends: keep`` for any weights, reduced to the constrained samples.

    With ``F`` the free and ``K`` the constrained samples, ``L_FF`` (rows and
    columns of the free samples) is tridiagonal, block diagonal over the
    stretches between constrained samples and irreducibly diagonally
    dominant. It is factored once by LAPACK's tridiagonal LU with partial
    pivoting (``dgttrf``: plain loops, no BLAS call per column), as the
    n x n matrix ``T`` that has identity rows at the constrained samples, so
    that every vector keeps the samples' order. The optimality conditions
    ``L D - r = 0``, ``(L^T r)_F = 0`` (``r`` the residual) then reduce to the k
    residuals ``r_K`` of the constrained rows::

        (I + M M^T) r_K = G c,    M = L_KF L_FF^-1,    G = L_KK - M L_FC,

    with ``r_F = -M^T r_K`` and ``D_F = L_FF^-1 (r_F - L_FC c)``. Row ``t`` of
    ``M`` lives on the two stretches beside sample ``K_t`` and is a multiple of
    the first or last row of ``L_FF^-1`` there, so ``M M^T`` is tridiagonal
    and needs only one solve with ``T^T`` and two right-hand sides.
    ``I + M M^T`` is symmetric positive definite with eigenvalues of at least
    1: well conditioned whatever the stretches' lengths. Soft rows
    ``w (v - c)`` make the constrained values ``v`` unknowns with
    ``G^T r_K + W^2 (v - c) = 0``, i.e. ``(I + M M^T + G W^-2 G^T) r_K = G c``
    (pentadiagonal). :data:`REDUCED_STEPS` step of iterative refinement on the
    full optimality conditions follows (one solve with ``T`` and one with
    ``T^T``). The pivots of ``K`` on long stretches come from the stretch's
    resistance to its constrained neighbour (:func:`grounded_pivots`), which
    keeps the solves accurate however long the stretch. O(n) time and memory.

    Parameters
    ----------
    a, b : ndarray, shape (n,)
        Laplacian coefficients (see :func:`laptraj.laplacian_coefficients`).
    edges : ndarray, shape (n - 1,)
        The umbrella weights ``w_{i,i+1}`` they come from: ``a_i = w_{i-1,i} /
        (w_{i-1,i} + w_{i,i+1})`` (see :func:`laptraj.solvers.laplace.edge_weights`).
    indices : ndarray of int, shape (k,)
        Sorted unique constrained samples; at least 3 samples stay free.
    penalties : ndarray, shape (k,), optional
        Soft-row weights ``omega * w_c``; ``None`` for hard constraints.
    steps : int, optional
        Refinement steps (default :data:`REDUCED_STEPS`).

    Raises
    ------
    ValueError
        Fewer than 3 free samples, soft weights too weak for the reduced
        system (see :data:`SOFT_RATIO_LIMIT`) or an ill-conditioned knot
        system (see :data:`PIVOT_LIMIT`): use :class:`BandedLaplace`.
    """

    #: A loop (see :class:`laptraj.solvers.cyclic_banded.CyclicReducedLaplace`).
    cyclic = False

    def __init__(self, a, b, edges, indices, penalties=None, *, steps: int | None = None):
        n, k = len(a), len(indices)
        self.n, self.k, self.a, self.b = n, k, a, b
        self.indices, self.penalties = indices, penalties
        if n - k < 3:
            raise ValueError("fewer than 3 free samples")
        self.steps = REDUCED_STEPS if steps is None else steps
        self.refined = self.steps > 0
        self.size = k
        fixed = np.zeros(n, dtype=bool)
        fixed[indices] = True
        self._factor_free(edges, fixed)
        self._find_stretches(fixed)
        del fixed
        self._end_rows()
        band, s_diag = self._knot_band()
        if penalties is not None:
            self._add_soft_rows(band, s_diag, penalties)
        self._factor_knots(band)

    # ---------------------------------------------------------------- set-up

    def _factor_free(self, edges, fixed) -> None:
        """Factor ``T`` (identity rows at the constrained samples) by ``dpttrf``; the
        pivots of the long stretches again, without cancellation (:func:`grounded_pivots`)."""
        lapack = _lapack()

        n = self.n
        joined = ~(fixed[1:] | fixed[:-1])  # both neighbours free: coupled in L_FF
        # T = Phi K: K the weighted graph Laplacian restricted to the free samples
        # (symmetric positive definite, tridiagonal), Phi = 1 / diag(K).
        inner = edges[:n - 1]
        diag = np.zeros(n)
        diag[:-1] += inner
        diag[1:] += inner
        if len(edges) == n:  # a loop (sample 0 constrained): the edge from n - 1 to 0
            diag[-1] += edges[-1]
        diag[fixed] = 1.0
        self._dk = diag[:, None]
        firsts, lasts = stretch_bounds(fixed)
        if np.all(lasts - firsts + 1 >= GROUNDED_FROM):  # every pivot grounded: no dpttrf
            dk, ek = np.ones(n), np.zeros(n - 1)
        else:
            dk, ek, info = lapack.dpttrf(diag, np.where(joined, -inner, 0.0))
            if info != 0:
                raise SolverError("the Laplacian system is singular: the constraints do not "
                                  "fix the trajectory")
        grounded_pivots(dk, ek, edges, fixed, (firsts, lasts))
        self._factors = (dk, ek)

    def _find_stretches(self, fixed) -> None:
        """Stretches: runs of free samples, and the constrained samples beside them."""
        n, k = self.n, self.k
        free = ~fixed
        starts = free & np.concatenate(([True], fixed[:-1]))
        ends = free & np.concatenate((fixed[1:], [True]))
        del free
        first, last = np.flatnonzero(starts), np.flatnonzero(ends)
        del starts, ends
        self.first, self.last = first, last
        slot = np.full(n + 1, -1)  # slot[-1] and slot[n] stay -1 (no sample)
        slot[self.indices] = np.arange(k)
        if self.cyclic:  # after sample n - 1 comes sample 0
            slot[n] = slot[0]
        self.left, self.right = slot[first - 1], slot[last + 1]
        if first[0] == 0:
            self.left[0] = -1

    def _end_rows(self) -> None:
        """Rows first and last of L_FF^-1 on each stretch: W = T^-T e_first, U = T^-T e_last."""
        first, last = self.first, self.last
        unit = np.zeros((self.n, 2), order="F")
        unit[first, 0] = 1.0
        unit[last, 1] = 1.0
        wu = self._solve(unit, trans="T")
        self.W, self.U = wu[:, 0], wu[:, 1]
        self.wf, self.wl = self.W[first], self.W[last]
        self.uf, self.ul = self.U[first], self.U[last]
        self.af = self.a[first]  # coefficient of the left constrained sample in row `first`
        self.bl = self.b[last]  # and of the right one in row `last`
        hasl, hasr = self.left >= 0, self.right >= 0
        self.hasl, self.hasr = hasl, hasr
        self.tl, self.tr = self.left[hasl], self.right[hasr]

    def _stretch_terms(self):
        """The stretches' terms of ``S = I + M M^T`` and ``G = L_KK - M L_FC``.

        Knot ``tr`` ends a stretch on its right, ``tl`` starts one on its
        left; ``(bl_, br_)`` are the two ends of a stretch between knots.
        Returns the knots, ``S``'s terms (at ``tl``, at ``tr``, between
        ``bl_`` and ``br_``, symmetric) and ``G``'s (at ``tl``, at ``tr``,
        ``G[br_, bl_]``, ``G[bl_, br_]``).
        """
        indices, first = self.indices, self.first
        ak, bk = self.a[indices], self.b[indices]
        ww = np.add.reduceat(self.W * self.W, first)
        uu = np.add.reduceat(self.U * self.U, first)
        wu_cross = np.add.reduceat(self.W * self.U, first)
        hasl, hasr, tl, tr = self.hasl, self.hasr, self.tl, self.tr
        both = hasl & hasr
        bl_, br_ = self.left[both], self.right[both]
        s_terms = (bk[tl] ** 2 * ww[hasl], ak[tr] ** 2 * uu[hasr],
                   bk[bl_] * ak[br_] * wu_cross[both])
        g_terms = (-(bk[tl] * self.af[hasl] * self.wf[hasl]),
                   -(ak[tr] * self.bl[hasr] * self.ul[hasr]),
                   -(ak[br_] * self.af[both] * self.uf[both]),
                   -(bk[bl_] * self.bl[both] * self.wl[both]))
        return (tl, tr, bl_, br_), s_terms, g_terms

    def _knot_band(self):
        """``S = I + M M^T`` in upper band storage ``(3, k)``, its diagonal; sets ``G``."""
        indices, k = self.indices, self.k
        ak, bk = self.a[indices], self.b[indices]
        (tl, tr, bl_, br_), (s_left, s_right, s_cross), g_terms = self._stretch_terms()
        # S = I + M M^T (tridiagonal), in upper band storage.
        s_diag = np.ones(k)
        s_diag[tr] += s_right
        s_diag[tl] += s_left
        s_off = np.zeros(k)  # s_off[t] = S[t-1, t]
        s_off[br_] = s_cross
        # G = L_KK - M L_FC (tridiagonal): g_lo[t] = G[t, t-1], g_up[t] = G[t, t+1].
        g_diag, g_lo, g_up = np.ones(k), np.zeros(k), np.zeros(k)
        adjacent = np.diff(indices) == 1
        g_up[:-1][adjacent] -= bk[:-1][adjacent]
        g_lo[1:][adjacent] -= ak[1:][adjacent]
        g_left, g_right, g_lower, g_upper = g_terms
        g_diag[tr] += g_right
        g_diag[tl] += g_left
        g_lo[br_] += g_lower
        g_up[bl_] += g_upper
        self.G = (g_lo, g_diag, g_up)
        band = np.zeros((3, k))
        band[2] = s_diag
        band[1] = s_off
        return band, s_diag

    def _add_soft_rows(self, band, s_diag, penalties) -> None:
        """``G W^-2 G^T`` added to the knot band (pentadiagonal), in place."""
        g_lo, g_diag, g_up = self.G
        with np.errstate(over="ignore", invalid="ignore"):
            h_lo = g_lo / np.roll(penalties, 1)
            h_0 = g_diag / penalties
            h_up = g_up / np.roll(penalties, -1)
            hh_diag = h_lo**2 + h_0**2 + h_up**2
            ratio = float(np.max(hh_diag / s_diag))
        if not ratio <= SOFT_RATIO_LIMIT:
            raise ValueError("soft weights too weak for the reduced system")
        band[2] += hh_diag
        band[1, 1:] += h_0[:-1] * h_lo[1:] + h_up[:-1] * h_0[1:]
        band[0, 2:] = h_up[:-2] * h_lo[2:]
        self.w2 = (penalties**2)[:, None]

    def _factor_knots(self, band) -> None:
        """Equilibrate the knot band to a unit diagonal and factor it (Cholesky)."""
        from scipy.linalg import cholesky_banded

        scale = 1.0 / np.sqrt(band[2])
        band[2] *= scale * scale
        band[1, 1:] *= scale[:-1] * scale[1:]
        band[0, 2:] *= scale[:-2] * scale[2:]
        self._scale = scale[:, None]
        self._cho = cholesky_banded(band, check_finite=False)
        # The equilibrated knot system has a unit diagonal: a small pivot means it is
        # ill conditioned (weights spanning many orders of magnitude along a stretch).
        if not float(np.min(self._cho[2])) ** 2 >= PIVOT_LIMIT:
            raise ValueError("ill-conditioned knot system")

    # ---------------------------------------------------------------- pieces

    def _solve(self, rhs, trans="N"):
        """``T^-1 rhs = K^-1 (diag(K) rhs)`` (or ``T^-T rhs = diag(K) K^-1 rhs``), in place
        for a Fortran-ordered ``rhs``."""
        lapack = _lapack()

        if trans == "N":
            rhs *= self._dk
        x, _ = lapack.dpttrs(*self._factors, rhs, overwrite_b=True)
        if trans == "T":
            x *= self._dk
        return x

    def _knot_solve(self, rhs):
        from scipy.linalg import cho_solve_banded

        return self._scale * cho_solve_banded((self._cho, False), self._scale * rhs,
                                              check_finite=False)

    def _l_kk(self, v):
        """``L_KK v`` (k, d): the constrained rows' terms in the constrained samples."""
        a, b, indices = self.a, self.b, self.indices
        out = v.copy()
        adjacent = np.diff(indices) == 1
        out[1:][adjacent] -= a[indices[1:][adjacent], None] * v[:-1][adjacent]
        out[:-1][adjacent] -= b[indices[:-1][adjacent], None] * v[1:][adjacent]
        return out

    def _g(self, v, transpose=False):
        """``G v`` (or ``G^T v``) for v (k, d)."""
        g_lo, g_diag, g_up = self.G
        out = g_diag[:, None] * v
        if transpose:
            out[:-1] += g_lo[1:, None] * v[1:]
            out[1:] += g_up[:-1, None] * v[:-1]
        else:
            out[1:] += g_lo[1:, None] * v[:-1]
            out[:-1] += g_up[:-1, None] * v[1:]
        return out

    def _m_ends(self, at_first, at_last):
        """``M y`` (k, d) from ``y = L_FF^-1 (...)`` at each stretch's first and last sample."""
        out = np.zeros((self.k, at_first.shape[1]))
        out[self.tr] -= self.a[self.indices[self.tr], None] * at_last[self.hasr]
        out[self.tl] -= self.b[self.indices[self.tl], None] * at_first[self.hasl]
        return out

    def _ends_of_solve(self, rhs):
        """``L_FF^-1 rhs`` at every stretch's first and last sample, without a solve:
        the dot products of ``rhs`` with the rows ``W`` and ``U`` of ``L_FF^-1``."""
        return _segment_dot(self.W, rhs, self.first), _segment_dot(self.U, rhs, self.first)

    def _add_lfc(self, out, v, sign):
        """``out[F] += sign * L_FC v``: the constrained values' terms in the free rows."""
        hasl, hasr = self.hasl, self.hasr
        out[self.first[hasl]] -= sign * self.af[hasl, None] * v[self.tl]
        np.add.at(out, self.last[hasr], -sign * self.bl[hasr, None] * v[self.tr])

    def _lfc_t(self, z_first, z_last):
        """``L_FC^T z`` (k, d) from z at every stretch's first and last sample."""
        out = np.zeros((self.k, z_first.shape[1]))
        out[self.tl] -= self.af[self.hasl, None] * z_first[self.hasl]
        out[self.tr] -= self.bl[self.hasr, None] * z_last[self.hasr]
        return out

    def _stretch_values(self, rk, out):
        """``out += -M^T r_K`` on the free samples (r_K (k, d), out Fortran-ordered)."""
        coef_w = np.zeros((len(self.first), rk.shape[1]))
        coef_u = np.zeros_like(coef_w)
        coef_w[self.hasl] = self.b[self.indices[self.tl], None] * rk[self.tl]
        coef_u[self.hasr] = self.a[self.indices[self.tr], None] * rk[self.tr]
        W, U = self.W, self.U
        if len(self.first) <= RUN_LOOP:
            # Stretch by stretch, in chunks that stay in cache for every column.
            bounds = np.append(self.first, self.n).tolist()
            tmp = np.empty(min(RESIDUAL_CHUNK, self.n))
            for s in range(len(self.first)):
                cw, cu = coef_w[s].tolist(), coef_u[s].tolist()
                for lo in range(bounds[s], bounds[s + 1], RESIDUAL_CHUNK):
                    hi = min(lo + RESIDUAL_CHUNK, bounds[s + 1])
                    t, w, u = tmp[:hi - lo], W[lo:hi], U[lo:hi]
                    for j in range(rk.shape[1]):
                        np.multiply(w, cw[j], out=t)
                        out[lo:hi, j] += t
                        np.multiply(u, cu[j], out=t)
                        out[lo:hi, j] += t
        else:
            bounds = np.append(self.first, self.n)
            runs = np.repeat(np.arange(len(self.first)), np.diff(bounds))
            lo = self.first[0]
            for j in range(rk.shape[1]):
                out[lo:, j] += W[lo:] * coef_w[runs, j]
                out[lo:, j] += U[lo:] * coef_u[runs, j]

    def _knots(self, h, c_soft):
        """``r_K`` and, soft, ``v`` from ``h`` and the soft targets."""
        if c_soft is None:
            return self._knot_solve(h), None
        rk = self._knot_solve(h + self._g(c_soft))
        return rk, c_soft - self._g(rk, transpose=True) / self.w2

    # ------------------------------------------------------------------ solve

    def solve(self, shifts: np.ndarray) -> np.ndarray:
        """The displacement ``D`` (n, d) for constraint shifts (k, d), in sorted order."""
        indices = self.indices
        shifts = np.asarray(shifts, dtype=float)
        n, d = self.n, shifts.shape[1]
        soft = self.penalties is not None
        # L_FC c is supported at the stretches' ends: L_FF^-1 of it there from W and U.
        g_first = np.zeros((len(self.first), d))
        g_last = np.zeros_like(g_first)
        if soft:
            h = np.zeros((self.k, d))
        else:
            g_first[self.hasl] = -self.af[self.hasl, None] * shifts[self.tl]
            g_last[self.hasr] = -self.bl[self.hasr, None] * shifts[self.tr]
            y_first = self.wf[:, None] * g_first + self.wl[:, None] * g_last
            y_last = self.uf[:, None] * g_first + self.ul[:, None] * g_last
            h = self._l_kk(shifts) - self._m_ends(y_first, y_last)
        rk, v = self._knots(h, shifts if soft else None)
        if v is None:
            v = shifts
        out = np.zeros((n, d), order="F")
        self._stretch_values(rk, out)
        r = out.copy(order="F")
        r[indices] = rk
        self._add_lfc(out, v, -1.0)
        out[indices] = v
        out = self._solve(out)
        for _ in range(self.steps):
            self._refine(out, r, shifts)
        return out

    def _residuals(self, out, r):
        """``L D - r`` and ``-(L^T r)`` (Fortran-ordered), column by column in chunks
        of :data:`RESIDUAL_CHUNK` samples (each chunk's operands stay in cache)."""
        n, d = out.shape
        row = np.empty((n, d), order="F")
        col = np.empty((n, d), order="F")
        tmp = np.empty(min(RESIDUAL_CHUNK, n))
        a, b = self.a, self.b
        for lo in range(0, n, RESIDUAL_CHUNK):
            hi = min(lo + RESIDUAL_CHUNK, n)
            lo1, hi1 = max(lo, 1), min(hi, n - 1)  # rows with a previous / a next sample
            tp, tn = tmp[:hi - lo1], tmp[:hi1 - lo]
            for j in range(d):
                x, s, rj, cj = out[:, j], r[:, j], row[lo:hi, j], col[lo:hi, j]
                # L D, then - r: L D and r are small against D, which cancels first.
                rj[:] = x[lo:hi]
                np.multiply(a[lo1:hi], x[lo1 - 1:hi - 1], out=tp)
                rj[lo1 - lo:] -= tp
                np.multiply(b[lo:hi1], x[lo + 1:hi1 + 1], out=tn)
                rj[:hi1 - lo] -= tn
                rj -= s[lo:hi]
                np.negative(s[lo:hi], out=cj)  # -(L^T r)
                np.multiply(a[lo + 1:hi1 + 1], s[lo + 1:hi1 + 1], out=tn)
                cj[:hi1 - lo] += tn
                np.multiply(b[lo1 - 1:hi - 1], s[lo1 - 1:hi - 1], out=tp)
                cj[lo1 - lo:] += tp
        return row, col

    def _refine(self, out, r, shifts):
        """One step of iterative refinement on the optimality conditions, in place.

        ``out`` (the displacement) and ``r`` (the residual) are Fortran-ordered; the
        residuals ``L D - r`` and ``-(L^T r)`` are formed column by column without
        temporaries of the full size.
        """
        indices = self.indices
        soft = self.penalties is not None
        row, col = self._residuals(out, r)
        col_k = col[indices]  # -(L^T r) at the knots
        col[indices] = 0.0
        z = self._solve(col, trans="T")
        del col
        z_first, z_last = z[self.first], z[self.last]
        f_first, f_last = self._ends_of_solve(row)
        h = row[indices] - self._m_ends(f_first, f_last) + self._m_ends(z_first, z_last)
        c_soft = None
        if soft:
            c_soft = col_k / self.w2 - (out[indices] - shifts)
            c_soft -= self._lfc_t(z_first, z_last) / self.w2
        drk, dv = self._knots(h, c_soft)
        # The residual's correction dr = z - M^T dr_K (free) and dr_K (knots); the
        # right-hand side dr_F - f_F - L_FC dv, built in row's place.
        dr = z
        self._stretch_values(drk, dr)
        r += dr
        r[indices] += drk
        np.subtract(dr, row, out=row)
        del dr, z
        if soft:
            self._add_lfc(row, dv, -1.0)
            row[indices] = dv
        else:
            row[indices] = 0.0
        out += self._solve(row)


#: Refinement steps of :class:`ReducedLaplace`. Three constraints, uniform
#: weights, against the exact references of the tests, n = 1e6 (stretches of
#: 5e5): with ``dpttrf``'s pivots plain 1.5e-7, one step 4.6e-9, two steps
#: 4.5e-12; with :func:`grounded_pivots` plain 1.6e-11, one step 5.9e-12
#: (n = 1e5: 7.1e-13 and 2.0e-13).
REDUCED_STEPS = 1
#: Stretches of at least this many free samples get :func:`grounded_pivots`
#: (``dpttrf``'s pivots lose about ``g^2 eps`` over a stretch of g samples).
GROUNDED_FROM = 4096
#: Smallest pivot of the equilibrated knot system (unit diagonal) the reduction
#: accepts; below it the augmented solve is used.
PIVOT_LIMIT = 1e-4
#: Up to this many stretches, vectors on the stretches are built one slice each.
RUN_LOOP = 64
#: Samples per chunk of :meth:`ReducedLaplace._residuals`.
RESIDUAL_CHUNK = 16384


def stretch_bounds(fixed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First and last sample of every run of free samples."""
    free = ~fixed
    firsts = np.flatnonzero(free & np.concatenate(([True], fixed[:-1])))
    lasts = np.flatnonzero(free & np.concatenate((fixed[1:], [True])))
    return firsts, lasts


def grounded_pivots(dk, ek, edges, fixed, bounds=None) -> None:
    """Replace ``dpttrf``'s factors of ``K`` on the long stretches, in place.

    On a stretch of free samples ``f..l`` eliminated from the left, the pivot
    is ``d_i = w_{i,i+1} + s_i`` (no right edge at ``i = n - 1``), where
    ``s_i`` is the conductance from sample ``i`` to the constrained sample
    before the stretch through the edges in between: ``1 / s_i = sum_{j=f-1}
    ^{i-1} 1 / w_{j,j+1}`` (resistances in series; ``s = 0`` on a stretch that
    starts the path). ``dpttrf`` forms the same pivot as ``w_{i-1,i} +
    w_{i,i+1} - w_{i-1,i}^2 / d_{i-1}``, a difference that cancels more as
    ``s_i`` shrinks along the stretch. The multipliers are ``-w_{i,i+1} / d_i``.
    ``edges`` has n - 1 entries, or n on a loop (sample 0 constrained);
    ``bounds``: the stretches' :func:`stretch_bounds`, when known.
    """
    firsts, lasts = stretch_bounds(fixed) if bounds is None else bounds
    long = lasts - firsts + 1 >= GROUNDED_FROM
    for f, last in zip(firsts[long].tolist(), lasts[long].tolist(), strict=True):
        # The edges to the right of f..last (on a loop, n edges: one after n - 1).
        stop = min(last + 1, len(edges))
        if f == 0:  # no constrained sample before the stretch (it ends at one: k >= 1)
            dk[f:stop] = edges[f:stop]
        else:
            s = np.reciprocal(edges[f - 1:last])  # resistances in series...
            np.cumsum(s, out=s)
            np.reciprocal(s, out=s)  # ... their conductance s_i
            np.add(edges[f:stop], s[:stop - f], out=dk[f:stop])
            if stop <= last:  # the path's last sample: no edge to its right
                dk[last] = s[-1]
        np.divide(edges[f:last], dk[f:last], out=ek[f:last])
        np.negative(ek[f:last], out=ek[f:last])


def _segment_dot(weights, values, starts):
    """``sum_i weights_i values_i`` over the segments beginning at ``starts`` (s, d)."""
    if len(starts) <= RUN_LOOP:
        bounds = np.append(starts, len(weights))
        return np.stack([weights[lo:hi] @ values[lo:hi]
                         for lo, hi in zip(bounds[:-1], bounds[1:], strict=True)])
    return np.add.reduceat(weights[:, None] * values, starts)
