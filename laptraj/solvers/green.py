"""Solves with the Laplacian's ``A = L_F^T L_F`` by two tridiagonal solves.

On an open path whose Laplacian rows are all kept, without soft targets,
with held samples ``H`` and free samples ``F``: ``L_F = L[:, F]`` is the
square tridiagonal ``T = L[F, F]`` (the free samples' own rows) and the
held samples' rows ``U^T = L[H, F]`` (at most two entries each), so
``A = T^T T + U U^T``. Every free stretch ends at a held sample, so ``T``
is nonsingular (its rows sum to zero but for those next to a held
sample). ``B^-1 = T^-1 T^-T`` takes two of LAPACK's tridiagonal solves:
where a diagonal scaling ``T = S T_s S^-1`` (within a factor of ``SCALING``;
none at all for uniform weights) makes it symmetric positive definite, with
``T_s``'s ``L D L^T`` (``dpttrs``: no pivoting and no division in its
recurrences, half the time of the pivoted solve: 16 against 30 us per
column at n = 1000), else with partial pivoting (``dgttrs`` on
``dgttrf``'s factor); and ``A^-1`` follows by Woodbury's formula from the
``|H|`` columns ``B^-1 U``, solved once.

A solve costs about a third of the banded augmented system's
(:class:`laptraj.solvers.active_laplace.LaplacianFactor`: ``2 n``
unknowns, seven diagonals): measured at n = 1e6, 47 ms against 122 ms per
column (one BLAS thread). Its results agree with the augmented system's to
1e-8 relative at n = 1e5 and 2e-6 at n = 1e6, the size of either one's
error (``eps cond(L)``, ``cond(L)`` of order ``n^2``), which the active
set's KKT refinement with the operator itself removes. :func:`build`
checks one column against the augmented factor and declines (None) on
anything else.
"""

from __future__ import annotations

import math

import numpy as np

from laptraj.solvers.lapack import lapack as _lapack

#: Held samples above which the Woodbury correction (one column each) is not used.
MAX_HELD = 16
#: The largest relative difference from the augmented factor's solve accepted.
AGREEMENT = 1e-4


class Tridiagonal:
    """``A^-1`` for ``A = L_F^T L_F`` (see the module docstring).

    ``a``/``b``: the Laplacian's row coefficients (row ``i`` is ``x_i - a_i
    x_{i-1} - b_i x_{i+1}``, zero beyond the ends), ``held`` (n,) bool.
    """

    def __init__(self, a: np.ndarray, b: np.ndarray, held: np.ndarray):
        lapack = _lapack()

        n = len(a)
        self.n = n
        self.free = np.flatnonzero(~held)
        F = self.free
        self.place = np.full(n, -1, np.intp)
        self.place[F] = np.arange(len(F))
        #: The free samples as a slice when they are one stretch (a view, no gather).
        self.span = slice(int(F[0]), int(F[-1]) + 1) if len(F) and F[-1] - F[0] + 1 == len(F) \
            else F
        near = np.diff(F) == 1                      # F[r + 1] == F[r] + 1
        lower = np.where(near, -a[F[1:]], 0.0)
        upper = np.where(near, -b[F[:-1]], 0.0)
        self._entries = (lower, upper)              # T's off-diagonals (its diagonal is 1)
        #: ``T`` made symmetric by a diagonal scaling and factored (``dpttrf``), or None
        self._sym = _symmetric(lower, upper)
        self._factor: tuple | None = None
        if self._sym is None:
            self._pivoted()  # (factored now: singular rows raise here)
        # U: one column per held sample, its row's entries on free neighbours.
        H = np.flatnonzero(held)
        U = np.zeros((len(F), len(H)))
        for k, h in enumerate(H):
            for j, coef in ((h - 1, a[h]), (h + 1, b[h])):
                if 0 <= j < n and not held[j]:
                    U[self.place[j], k] = -coef
        self.U = U
        self.Y = self._b_inverse(U)                   # B^-1 U
        self.S = np.eye(len(H)) + U.T @ self.Y        # I + U^T B^-1 U
        #: Y S^-1, for :meth:`solve`'s correction (S = I + U^T B^-1 U has its eigenvalues
        #: at 1 or above: no conditioning to lose)
        self.W = None
        if len(H):
            _, _, WT, info = lapack.dgesv(self.S, self.Y.T)  # (np.linalg.solve's wrapper
            if info != 0:                                     # costs more)
                raise np.linalg.LinAlgError("the held samples' correction is singular")
            self.W = WT.T

    def _pivoted(self) -> tuple:
        """``T``'s LU factor with partial pivoting (``dgttrf``), made when first needed."""
        if self._factor is None:
            lower, upper = self._entries
            dl, d, du, du2, ipiv, info = _lapack().dgttrf(lower, np.ones(len(self.free)),
                                                            upper)
            if info != 0:
                raise np.linalg.LinAlgError("the free samples' Laplacian rows are singular")
            self._factor = (dl, d, du, du2, ipiv)
        return self._factor

    def _b_inverse(self, V: np.ndarray) -> np.ndarray:
        """``B^-1 V = T^-1 T^-T V`` for the columns of ``V`` (free samples).

        Where ``T = S T_s S^-1`` with ``T_s`` symmetric positive definite
        (:func:`_symmetric`), ``B^-1 = S T_s^-1 S^-2 T_s^-1 S``: two of LAPACK's
        ``dpttrs`` on ``T_s``'s ``L D L^T`` (no pivoting, no division in its
        recurrences: half the time of ``dgttrs`` on ``T``'s pivoted LU); else by
        ``dgttrs``."""
        lapack = _lapack()

        if self._sym is not None:
            df, ef, scale = self._sym
            x, info = lapack.dpttrs(df, ef, V if scale is None else scale[:, None] * V)
            if scale is not None:
                x /= (scale * scale)[:, None]
            z, info2 = lapack.dpttrs(df, ef, x, overwrite_b=1)
            if scale is not None:
                z *= scale[:, None]
        else:
            x, info = lapack.dgttrs(*self._pivoted(), V, trans="T")
            z, info2 = lapack.dgttrs(*self._pivoted(), x)
        if info or info2:
            raise np.linalg.LinAlgError("the tridiagonal solve failed")
        return z

    def b_times(self, X: np.ndarray, absolute: bool = False) -> np.ndarray:
        """``B X = T^T (T X)`` for the columns of ``X`` (free samples), from the entries
        themselves; ``absolute``: with their absolute values (for ``X >= 0``, a bound of
        the rounding of computing ``B X`` in units of eps)."""
        lower, upper = self._entries
        if absolute:
            lower, upper = abs(lower), abs(upper)
        if X.ndim == 2:
            lower, upper = lower[:, None], upper[:, None]
        t = X.copy()                       # T X: x_r + lower_r-1 x_r-1 + upper_r x_r+1
        t[1:] += lower * X[:-1]
        t[:-1] += upper * X[1:]
        out = t.copy()                     # T^T t
        out[:-1] += lower * t[1:]
        out[1:] += upper * t[:-1]
        return out

    def backward_error(self) -> float:
        """The residual of ``B Y = U`` relative to the size of its terms (a few eps for a
        stable factorization; also checks it where no sample is held: 0)."""
        if not self.U.size:
            return 0.0
        residual = self.b_times(self.Y) - self.U
        size = self.b_times(abs(self.Y), absolute=True) + abs(self.U)
        return float(abs(residual).max()) / max(float(size.max()), 1e-300)

    def solve(self, C: np.ndarray) -> np.ndarray:
        """``A^-1 C`` for the columns of ``C`` (free samples, (|F|, k))."""
        Z = self._b_inverse(C)
        if self.W is not None:
            V = self.U.T @ Z
            if self.W.shape[1] == 1 and Z.flags.f_contiguous:
                # one held sample: the correction's entries are single products, the same
                # numbers in either order; formed as the transpose of (V^T W^T) it has Z's
                # (Fortran) order, and is taken from Z in place (a product in the other
                # order and a subtraction across orders cost twice as much)
                Z -= np.dot(V.T, self.W.T).T
            else:
                Z = Z - self.W @ V
        return Z


#: The largest ratio of :func:`_symmetric`'s scaling factors (beyond it, ``T``'s pivoted LU).
SCALING = 4.0


def _symmetric(lower: np.ndarray, upper: np.ndarray):
    """``(d, e, s)``: ``T = S T_s S^-1`` (``S = diag(s)``, None: the identity) with ``T_s``
    symmetric positive definite, factored as ``L D L^T`` by ``dpttrf`` (``d``, ``e``); or
    None where ``T`` is not so (an off-diagonal pair of different signs or one zero, a
    scaling beyond ``SCALING``, a factorization that fails).

    ``T`` has a unit diagonal and off-diagonals ``lower`` (``T[r + 1, r]``) and ``upper``
    (``T[r, r + 1]``): with ``s_{r+1} / s_r = sqrt(lower_r / upper_r)`` the pair becomes
    ``-sqrt(lower_r upper_r)`` twice. ``T`` is an M-matrix (the Laplacian's ``a, b >= 0``),
    so ``T_s``, similar to it, has positive eigenvalues.
    """
    lapack = _lapack()

    if not len(lower):
        return None
    product = lower * upper
    coupled = product > 0
    if not np.all(coupled | ((lower == 0) & (upper == 0))):
        return None
    m = len(lower) + 1
    e = np.where(coupled, np.copysign(np.sqrt(np.where(coupled, product, 0.0)), upper), 0.0)
    scale = None
    if not np.array_equal(lower, upper):
        ratio = np.sqrt(np.where(coupled, lower, 1.0) / np.where(coupled, upper, 1.0))
        scale = np.empty(m)
        scale[0] = 1.0
        np.cumprod(ratio, out=scale[1:])
        if not (np.all(np.isfinite(scale))
                and float(scale.max()) <= SCALING * float(scale.min())):
            return None
    d, ef, info = lapack.dpttrf(np.ones(m), e)
    if info != 0 or not np.all(d > 0):
        return None
    return d, ef, scale


#: The largest backward error of :func:`build`'s check without a ``check`` function
#: (:meth:`Tridiagonal.backward_error`; a stable solve's is a few eps).
BACKWARD = 1e-12


def build(a: np.ndarray, b: np.ndarray, rows: np.ndarray, held: np.ndarray, w: np.ndarray,
          check=None) -> Tridiagonal | None:
    """A :class:`Tridiagonal` where it applies and agrees with ``check``, else None.

    ``check(sample)``: the augmented factor's Green's column of one free
    sample (n,), compared with this one's. Without it, the held samples'
    columns ``Y = B^-1 U`` (solved for anyway) must have a backward error within
    ``BACKWARD`` (:meth:`Tridiagonal.backward_error`).
    """
    n = len(a)
    count = int(np.count_nonzero(held))
    if n < 3 or not np.all(rows) or np.any(w != 0) or not 1 <= count <= MAX_HELD:
        return None
    try:
        found = Tridiagonal(a, b, held)
    except np.linalg.LinAlgError:
        return None
    if check is None:
        error = found.backward_error()
        ok = math.isfinite(error) and error <= BACKWARD and np.all(np.isfinite(found.Y))
        return found if ok else None
    sample = int(found.free[len(found.free) // 2])
    unit = np.zeros((len(found.free), 1))
    unit[found.place[sample], 0] = 1.0
    mine = found.solve(unit)[:, 0]
    theirs = np.asarray(check(sample))[found.free]
    size = float(np.abs(theirs).max())
    if not np.all(np.isfinite(mine)) or float(np.abs(mine - theirs).max()) > AGREEMENT * size:
        return None
    return found


class Semiseparable:
    """The entries of ``A^-1`` for :class:`Tridiagonal`'s ``A``, each in O(1) after O(n).

    On each free stretch (a block of ``T``, irreducible), ``G = T^-1`` is
    semiseparable: ``G_ij = x_i y_j`` for ``i >= j`` and ``u_i v_j`` for
    ``i <= j``, ``x`` and ``u`` the block's first and last columns, ``y``
    and ``v`` its last and first rows scaled (four tridiagonal solves for
    every block at once). Then ``B^-1 = G G^T`` is, for ``i <= k``,
    ``x_i x_k sum_{j <= i} y_j^2 + u_i x_k sum_{i < j <= k} v_j y_j +
    u_i u_k sum_{j > k} v_j^2``, from three running sums, and ``A^-1`` follows
    by the Woodbury correction of :class:`Tridiagonal` (its columns ``B^-1 U``
    at the entries asked for). ``T`` is an M-matrix (``a, b >= 0`` with
    ``a + b = 1``), so ``G > 0`` and every term is positive: an entry has
    the rounding error of its sums (about ``eps`` times a stretch's length
    relative), far below a solve's ``eps cond(L)``. A column restricted to a
    few samples costs that many entries, not a pass over the path.
    :meth:`of` declines (None) when a generator is not positive and finite.
    """

    def __init__(self, tri: Tridiagonal, x, u, y, v, block):
        self.tri = tri
        self.x, self.u, self.block = x, u, block
        self.yy = np.empty_like(y)       # sum_{j <= i} y_j^2 (within the block)
        self.vy = np.empty_like(y)       # sum_{j <= i} v_j y_j
        self.vv = np.empty_like(y)       # sum_{j > i} v_j^2
        starts = np.flatnonzero(np.r_[True, block[1:] != block[:-1]])
        ends = np.r_[starts[1:], len(block)]
        for s, e in zip(starts, ends, strict=True):
            np.cumsum(y[s:e] ** 2, out=self.yy[s:e])
            np.cumsum(v[s:e] * y[s:e], out=self.vy[s:e])
            tail = np.cumsum((v[s:e] ** 2)[::-1])[::-1]
            self.vv[s:e - 1] = tail[1:]
            self.vv[e - 1] = 0.0
        self.Yt = np.ascontiguousarray(tri.Y.T) if tri.S.size else None  # (|H|, |F|)
        self.W = (np.linalg.solve(tri.S, tri.Y.T).T.copy() if tri.S.size else None)  # Y S^-1

    @classmethod
    def of(cls, tri: Tridiagonal) -> Semiseparable | None:
        lapack = _lapack()

        m = len(tri.free)
        if m == 0:
            return None
        block = np.cumsum(np.r_[0, np.diff(tri.free) != 1])
        first = np.flatnonzero(np.r_[True, block[1:] != block[:-1]])
        last = np.r_[first[1:] - 1, m - 1]
        E = np.zeros((m, 2), order="F")
        E[first, 0] = 1.0
        E[last, 1] = 1.0
        cols, info = lapack.dgttrs(*tri._pivoted(), E)
        rows, info2 = lapack.dgttrs(*tri._pivoted(), E, trans="T")
        if info or info2:
            return None
        x, u = cols[:, 0], cols[:, 1]          # the blocks' first and last columns of G
        y = rows[:, 1] / np.repeat(x[last], np.diff(np.r_[first, m]))
        v = rows[:, 0] / np.repeat(u[first], np.diff(np.r_[first, m]))
        gens = np.concatenate([x, u, y, v])
        if not (np.all(np.isfinite(gens)) and np.all(gens > 0)):
            return None
        return cls(tri, x, u, y, v, block)

    def entries(self, targets: np.ndarray, sources: np.ndarray) -> np.ndarray:
        """``A^-1[targets, sources]`` (positions among the free samples), (len(targets),
        len(sources))."""
        i, k = targets[:, None], sources[None, :]
        lo, hi = np.minimum(i, k), np.maximum(i, k)
        xh = self.x[hi]
        ul = self.u[lo]
        out = self.x[lo] * xh * self.yy[lo]
        out += ul * xh * (self.vy[hi] - self.vy[lo])
        out += ul * self.u[hi] * self.vv[hi]
        out *= self.block[targets][:, None] == self.block[sources][None, :]
        if self.W is not None and self.Yt is not None:
            out -= self.W[targets] @ self.Yt[:, sources]
        return out

    def on(self, targets: np.ndarray) -> OnTargets:
        """:meth:`entries` for these ``targets`` (sorted) and any sources (:class:`OnTargets`)."""
        return OnTargets(self, targets)


class OnTargets:
    """:meth:`Semiseparable.entries` at fixed sorted ``targets``: their generators gathered
    once, each source's column then by slices on either side of it (no gather)."""

    def __init__(self, semi: Semiseparable, targets: np.ndarray):
        self.semi, self.targets = semi, targets
        self.x, self.u = semi.x[targets], semi.u[targets]
        self.xyy = self.x * semi.yy[targets]
        self.vy, self.uvv = semi.vy[targets], self.u * semi.vv[targets]
        self.block = semi.block[targets]
        self.one_block = bool(semi.block[-1] == semi.block[0])
        self.W = None if semi.W is None else semi.W[targets]

    def columns(self, sources: np.ndarray) -> np.ndarray:
        """``A^-1[targets, sources]`` (len(targets), len(sources))."""
        semi = self.semi
        out = np.empty((len(sources), len(self.targets)))
        split = np.searchsorted(self.targets, sources, side="right")
        for r, k in enumerate(np.asarray(sources, np.intp).tolist()):
            p = int(split[r])
            xk, uk, vyk = semi.x[k], semi.u[k], semi.vy[k]
            row = out[r]
            # targets i <= k: x_i x_k yy_i + u_i (x_k (vy_k - vy_i) + u_k vv_k)
            row[:p] = self.xyy[:p] * xk + self.u[:p] * (xk * (vyk - self.vy[:p])
                                                         + uk * semi.vv[k])
            # targets i > k: x_k yy_k x_i + u_k (x_i (vy_i - vy_k) + u_i vv_i)
            row[p:] = (xk * semi.yy[k]) * self.x[p:] + uk * (self.x[p:] * (self.vy[p:] - vyk)
                                                             + self.uvv[p:])
            if not self.one_block:
                row[self.block != semi.block[k]] = 0.0
        out = out.T
        if self.W is not None and semi.Yt is not None:
            out = out - self.W @ semi.Yt[:, sources]
        return out
