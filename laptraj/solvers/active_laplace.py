"""The Laplacian objective's convex QP by the exact active-set method.

A :class:`laptraj.solvers.qp.Problem` on an open path (the Laplacian
objective ``||L (P' - P)||^2`` over the kept rows, soft targets, the held
samples eliminated) under its tolerance balls, regions, bounds, directions
and any half-spaces, in the step ``u = P' - B`` from the base ``B`` (the
reference with the held samples at their targets). The objective's Hessian
``H = 2 (L^T L + W) (x) I_d`` is factored once per problem, not squared:
each coordinate's ``(L^T L + W) z = c`` is the banded augmented system
``[alpha I, L; L^T, -W / alpha] [s; z] = [0; -alpha c]`` (Bjorck's, as in
:mod:`laptraj.solvers.banded`), factored by LAPACK's banded LU, so a solve
with ``H`` has the error of ``eps cond(L)``, not ``eps cond(L)^2``
(:class:`LaplacianFactor`); where every row is kept, no target is soft and 1
to 16 samples are held, by the free samples' own tridiagonal rows instead
(:mod:`laptraj.solvers.green`, the same error, about half the cost).

:func:`solve` then runs the dual active-set method of
:mod:`laptraj.solvers.active_set` (Goldfarb and Idnani; the balls held on
their spheres by Newton's method), optionally warm-started from the
working set of an earlier solve (the obstacle loop's previous
linearisation): a solve costs one banded solve per row that enters, and
the KKT residuals are refined with ``H`` itself. It returns None, for the
caller's interior-point method, on what it does not take: a closed path, a
Hessian that is singular without the constraints (no held or soft
sample), a convex block on held samples only, or a working set the method
gives up on.
"""

from __future__ import annotations

import collections
import dataclasses
import math

import numpy as np

from laptraj._validate import unique_sorted
from laptraj.solvers import active_set, green
from laptraj.solvers.lapack import lapack as _lapack

SOLVER = "active set"

#: Unknowns (n d) above which the interior-point method solves instead: the
#: active set keeps a dense column of n d numbers per working row (32 MB at
#: this limit) and its Green's columns within ``GREEN_BUDGET``. Obstacle
#: contacts are points (two to four working rows on the constraints
#: benchmark's edit at every n), so a solve takes a few banded solves and
#: products of n d numbers: at n = 5e4 (2-D), 20 obstacle linearisations took
#: 88.6 s by the interior-point method (about 26 Newton systems each) and
#: 7.9 s by this method.
MAX_UNKNOWNS = 4_000_000
#: Numbers the Green's columns may hold before they are dropped and
#: recomputed as needed (a bound on the memory they take, 160 MB).
GREEN_BUDGET = 20_000_000
#: Numbers a cold start's prefetched Green's columns may hold (:meth:`LaplacianFactor.prefetch`):
#: 32 columns at n = 1e4, none from n = 3.2e5 on, where each column costs its own O(n) pass.
PREFETCH_NUMBERS = 320_000
#: Numbers the rows' columns ``H^-1 c_k`` on the touched samples (:class:`OnSamples`) kept
#: during a solve may hold (64 MB; as many for their samples' Green's columns there): the
#: least recently used ones beyond it are dropped (recomputed if needed again).
ROW_NUMBERS = 8_000_000
#: Samples from which the Green's columns and the KKT refinement's solves go
#: through the free samples' tridiagonal rows (:mod:`laptraj.solvers.green`,
#: a third of the banded augmented solve's cost) where they apply.
TRIDIAGONAL_FROM = 20_000
#: Below ``TRIDIAGONAL_FROM`` samples, the tridiagonal rows' solves where they apply too
#: (checked by their backward error, :func:`green.build`), without the augmented LU: at
#: n = 1000 the tridiagonal factorization costs a tenth of the augmented one and a column's
#: solve about half (a solve's error is ``eps cond(L)`` either way, which the KKT
#: refinement with the operator itself removes).
CHECKED_TRIDIAGONAL = True
#: Samples apart (at most) that a cold start's prefetch counts as one stretch of violated
#: rows (:meth:`LaplacianFactor.prefetch`).
STRETCH_GAP = 2

def _apply_l(a, b, rows, x):
    """``L x`` (rows not kept give 0) for the open path's coefficients; ``x`` (n, ...)."""
    shape = (len(a),) + (1,) * (x.ndim - 1)
    out = x.copy()
    out[1:] -= a[1:].reshape((-1,) + shape[1:]) * x[:-1]
    out[:-1] -= b[:-1].reshape((-1,) + shape[1:]) * x[1:]
    out[~rows] = 0.0
    return out


def _apply_lt(a, b, rows, s):
    """``L^T s`` for the open path's coefficients (rows not kept ignored)."""
    s = np.where(rows.reshape((-1,) + (1,) * (s.ndim - 1)), s, 0.0)
    shape = (-1,) + (1,) * (s.ndim - 1)
    out = s.copy()
    out[:-1] -= a[1:].reshape(shape) * s[1:]
    out[1:] -= b[:-1].reshape(shape) * s[:-1]
    return out


def _alpha(n: int, anchors: np.ndarray) -> float:
    """Bjorck's scale: about the smallest singular value of ``L`` with ``anchors`` held."""
    # (banded._alpha's estimate in Python numbers, the same value: the gaps are
    # integers, exact as floats)
    at = sorted(set(np.asarray(anchors).tolist()))
    gaps = [b - a for a, b in zip(at[:-1], at[1:], strict=True)]
    g = float(max(max(gaps, default=1), 2 * at[0] + 1, 2 * (n - 1 - at[-1]) + 1, 1))
    return min(1.0, 0.5 * math.pi**2 / g**2)


class Columns(collections.OrderedDict):
    """Columns by key within a budget of ``numbers``: the least recently used beyond it are
    dropped by :meth:`trim` (never those of the call that asked for them)."""

    def __init__(self, numbers: int):
        super().__init__()
        self.numbers, self.held = numbers, 0

    def put(self, key, column: np.ndarray) -> None:
        old = self.get(key)
        if old is not None:
            self.held -= old.size
        self[key] = column
        self.held += column.size

    def take(self, keys) -> list:
        """The columns of ``keys`` (all present), marked as the most recently used."""
        out = []
        for key in keys:
            self.move_to_end(key)
            out.append(self[key])
        return out

    def trim(self, keep: int) -> None:
        """Drop the least recently used until within the budget, the last ``keep`` kept."""
        while self.held > self.numbers and len(self) > keep:
            _, column = self.popitem(last=False)
            self.held -= column.size

    def clear(self) -> None:
        super().clear()
        self.held = 0


def solve_rows_within(factor, rows, which: np.ndarray) -> np.ndarray:
    """:meth:`active_set.Factor.solve_rows` with ``factor.columns`` a :class:`Columns`."""
    keys = active_set.row_keys(rows, which)
    columns = factor.columns
    missing = [a for a, key in enumerate(keys) if key not in columns]
    if missing:
        z = factor.row_columns(rows, np.asarray(which, np.intp)[missing])
        for col, a in enumerate(missing):
            columns.put(keys[a], z[:, col])
    found = columns.take(keys)
    columns.trim(len(set(keys)))
    if len(found) == 1:
        return found[0][:, None]
    out = np.empty((len(found), len(found[0])))
    for col, column in enumerate(found):
        out[col] = column
    return out.T


class LaplacianFactor(active_set.Factor):
    """``H = 2 (L^T L + W) (x) I_d`` on the free samples (the identity on the held ones),
    factored by the banded augmented LU; the gradient ``grad`` and unconstrained ``step``
    at the base.

    ``H^-1`` of a row is ``1/2`` the columns of ``A^-1 = (L^T L + W)^-1`` (the
    Green's function of the path) at the row's samples, one per coordinate:
    they are solved for once per sample and kept (:meth:`green`), so a row
    re-linearised on the same samples costs no banded solve.
    """

    settle = 1e-9
    rough_signs = True  # the augmented factor: solves to eps cond(L)
    # an unrefined solve is hardly ever at rounding (eps cond(L), cond(L) of order n^2;
    # none on the constraints benchmark): the first correction is made without testing
    # for it (at worst a correction at rounding level)
    rounding_first = False

    def __init__(self, problem, base: np.ndarray, held: np.ndarray):
        lapack = _lapack()

        n, d = base.shape
        self.n, self.d = n, d
        self.a = np.array(problem.a, dtype=float)   # no neighbour beyond the ends
        self.a[0] = 0.0
        self.b = np.array(problem.b, dtype=float)
        self.b[-1] = 0.0
        self.rows = np.asarray(problem.rows, dtype=bool)
        self.held = held                      # (n,) samples held
        self.w = np.zeros(n)                  # soft weights squared
        if len(problem.soft):
            np.add.at(self.w, problem.soft, np.asarray(problem.soft_penalties, float) ** 2)
        self.w[held] = 0.0
        anchors = np.concatenate([np.flatnonzero(held), np.asarray(problem.soft, np.intp)])
        self.alpha = _alpha(n, anchors)
        self.tri = None
        self.lu = self.piv = None
        self._semi: green.Semiseparable | bool | None = None
        if n < TRIDIAGONAL_FROM and CHECKED_TRIDIAGONAL:
            # checked by its backward error (no augmented LU to compare with), and used
            # without the semiseparable entries (OnSamples)
            self.tri = green.build(self.a, self.b, self.rows, held, self.w)
            self._semi = False
        if self.tri is None:
            ab, self.kl, self.ku = self._band()
            self.lu, self.piv, info = lapack.dgbtrf(ab, self.kl, self.ku, overwrite_ab=True)
            if info != 0:
                raise np.linalg.LinAlgError("the augmented Laplacian system is singular")
        move = base - problem.reference
        # (no move, as when every held sample's target is its reference point: no gradient)
        grad = 2.0 * self._free(self._lt_l(move)) if move.any() else np.zeros_like(base)
        if len(problem.soft):
            miss = np.zeros_like(base)
            miss[problem.soft] = base[problem.soft] - problem.soft_targets
            grad += 2.0 * self._free(self.w[:, None] * miss)
        self.grad = grad.ravel()
        # (no gradient, as when every held sample's target is its reference point and
        # no target is soft: the unconstrained step is 0, without a banded solve)
        self.step = -self.solve(self.grad) if self.grad.any() else np.zeros(n * d)
        if n >= TRIDIAGONAL_FROM:
            self.tri = green.build(self.a, self.b, self.rows, held, self.w,
                                   lambda s: self._augmented_green(np.array([s]))[:, 0])
            if self.tri is not None:
                # every later solve goes through the tridiagonal rows: the augmented
                # LU (20 n numbers, 160 MB at n = 1e6) is not kept
                self.lu = self.piv = None
        self.columns: dict[bytes, np.ndarray] = {}
        self._store = np.zeros((0, n))     # the Green's columns, one per row
        self.stored = 0                    # how many are kept
        self._slot = np.full(n, -1, np.intp)
        self._units: dict[int, np.ndarray] = {}

    def _free(self, x):
        x[self.held] = 0.0
        return x

    def _band(self):
        """The augmented matrix (unknowns ``s_j, z_j`` at ``2 j, 2 j + 1``) in LAPACK's layout."""
        n, a, b, rows, held = self.n, self.a, self.b, self.rows, self.held
        free = ~held
        kl = ku = 3
        ab = np.zeros((2 * kl + ku + 1, 2 * n), order="F")

        def diag(offset):  # K[i, j] at ab[kl + ku + i - j, j]; diag(o)[j] is K[j + o, j]
            return ab[kl + ku + offset]

        ra, rb = np.where(rows, a, 0.0), np.where(rows, b, 0.0)
        # s-rows 2i: alpha s_i + z_i - a_i z_{i-1} - b_i z_{i+1} (free z only); s_i = 0
        # for a row not kept.
        diag(0)[0::2] = np.where(rows, self.alpha, 1.0)
        diag(-1)[1::2] = rows & free                          # K[2i, 2i+1]
        diag(1)[1:-2:2] = np.where(free[:-1], -ra[1:], 0.0)   # K[2i, 2i-1]
        diag(-3)[3::2] = np.where(free[1:], -rb[:-1], 0.0)    # K[2i, 2i+3]
        # z-rows 2j+1: sum_i L_ij s_i - (w_j / alpha) z_j for free j; z_j for held j.
        diag(0)[1::2] = np.where(held, 1.0, -self.w / self.alpha)
        diag(1)[0::2] = free & rows                           # K[2j+1, 2j]
        diag(-1)[2::2] = np.where(free[:-1], -ra[1:], 0.0)    # K[2j+1, 2j+2]
        diag(3)[0:-2:2] = np.where(free[1:], -rb[:-1], 0.0)   # K[2j+1, 2j-2]
        return ab, kl, ku

    def solve_many(self, rhs: np.ndarray) -> np.ndarray:
        """``H^-1 R`` for the columns of ``R`` (n d, k)."""
        lapack = _lapack()

        n, d = self.n, self.d
        k = rhs.shape[1]
        R = rhs.reshape(n, d * k)
        if self.tri is not None:
            out = R.copy()
            span = self.tri.span
            out[span] = self.tri.solve(0.5 * R[span])
            return out.reshape(n * d, k)
        aug = np.zeros((2 * n, d * k), order="F")
        # K [s; z] = [0; -c / alpha] gives (L^T L + W) z = c, here c = R / 2.
        if k == 1:  # (one factor per number: a broadcast over d columns costs more)
            np.multiply(R, self._rhs_scale(), out=aug[1::2])
        else:
            aug[1::2] = np.where(self.held[:, None], R, (-0.5 / self.alpha) * R)
        x, info = lapack.dgbtrs(self.lu, self.kl, self.ku, aug, self.piv)
        if info != 0:
            raise np.linalg.LinAlgError("dgbtrs failed")
        return np.ascontiguousarray(x[1::2]).reshape(n * d, k)

    def _rhs_scale(self) -> np.ndarray:
        """The factor (n, d) of each right-hand side number in :meth:`solve_many`'s
        augmented system: 1 on the held samples, ``-1 / (2 alpha)`` on the others."""
        scale = self.__dict__.get("_scale")
        if scale is None:
            scale = self._scale = np.where(self.held, 1.0, -0.5 / self.alpha).repeat(
                self.d).reshape(self.n, self.d)
        return scale

    def refine_step(self, rounds: int = 4) -> None:
        """The unconstrained step refined with ``H`` itself until its residual is at the
        rounding error of computing it (once per factor)."""
        if self.__dict__.get("_step_refined"):
            return
        self._step_refined = True
        eps = 2.0 * active_set.EPS
        for _ in range(rounds):
            r = -self.grad - self.times(self.step)
            if np.all(abs(r) <= eps * (abs(self.grad) + self.times_abs(abs(self.step)))):
                break
            self.step = self.step + self.solve(r)

    def semiseparable(self) -> green.Semiseparable | None:
        """The Green's function's entries one by one (:class:`green.Semiseparable`), where
        the tridiagonal path applies and one column agrees with its solve; else None."""
        tri = self.tri
        if self._semi is None:
            self._semi = False
            semi = green.Semiseparable.of(tri) if tri is not None else None
            if semi is not None and tri is not None:
                sample = int(tri.free[len(tri.free) // 2])
                unit = np.zeros((len(tri.free), 1))
                unit[tri.place[sample], 0] = 1.0
                theirs = tri.solve(unit)[:, 0]
                mine = semi.entries(np.arange(len(tri.free)), tri.place[[sample]])[:, 0]
                size = float(np.abs(theirs).max())
                if float(np.abs(mine - theirs).max()) <= green.AGREEMENT * size:
                    self._semi = semi
                    self.refine_step()
        return self._semi if isinstance(self._semi, green.Semiseparable) else None

    def green(self, samples: np.ndarray) -> np.ndarray:
        """The columns ``A^-1 e_s`` (n, len(samples)) of the free ``samples``."""
        return self.green_rows(samples).T

    def green_rows(self, samples: np.ndarray) -> np.ndarray:
        """:meth:`green` transposed, (len(samples), n): each column kept as a row."""
        samples = np.asarray(samples, np.intp)
        slots = self._slot[samples]
        if slots.size and slots.min() < 0:
            new = unique_sorted(samples[slots < 0])
            if (self.stored + len(new)) * self.n > GREEN_BUDGET:
                self.stored, self._slot[:] = 0, -1
                new = unique_sorted(samples)
                if len(new) * self.n > GREEN_BUDGET:
                    raise np.linalg.LinAlgError("too many Green's columns at once")
            self._add_green(new)
            slots = self._slot[samples]
        return self._store[slots]

    def _augmented_green(self, new: np.ndarray) -> np.ndarray:
        """The Green's columns (n, len(new)) of the free samples ``new`` by the banded LU."""
        lapack = _lapack()

        aug = np.zeros((2 * self.n, len(new)), order="F")
        aug[2 * new + 1, np.arange(len(new))] = -1.0 / self.alpha
        x, info = lapack.dgbtrs(self.lu, self.kl, self.ku, aug, self.piv)
        if info != 0:
            raise np.linalg.LinAlgError("dgbtrs failed")
        return x[1::2]

    def _add_green(self, new: np.ndarray) -> None:
        tri, x = self.tri, None
        if tri is not None:
            unit = np.zeros((len(tri.free), len(new)))
            unit[tri.place[new], np.arange(len(new))] = 1.0
            free = tri.solve(unit)  # (Fortran order: its transpose is C-ordered)
        else:
            x = self._augmented_green(new)
        need = self.stored + len(new)
        if need > len(self._store):  # room for twice as many, within the budget
            room = max(need, min(2 * len(self._store), GREEN_BUDGET // self.n), 8)
            grown = np.empty((room, self.n))
            grown[: self.stored] = self._store[: self.stored]
            self._store = grown
        if tri is not None:  # the columns written as rows on the free samples, zeros elsewhere
            block = self._store[self.stored: need]
            block[:] = 0.0
            block[:, tri.span] = free.T
        elif x is not None:
            self._store[self.stored: need] = x.T
        self._slot[new] = self.stored + np.arange(len(new))
        self.stored = need

    def prefetch(self, rows, which: np.ndarray) -> None:
        """The Green's columns a cold start's first rows need, solved for in one banded
        solve (a solve's cost is mostly per column of the band, not per right-hand side).

        ``which``: the violated rows, the most violated first. Their samples fall into
        stretches (samples at most ``STRETCH_GAP`` apart: an obstacle's crossing, a region's
        or a ball's sample); the rows that join first are the most violated of each
        stretch, and the rise then moves along a stretch, so the samples of each
        stretch's most violated row are prepared, for up to ``active_set.PREFETCH``
        stretches, as many as the budget holds without dropping any kept. (The sixteen
        most violated rows' samples, prepared before, lay in one stretch on the
        constraints benchmark's convex solve: one of their nine columns was used.)
        """
        if not len(which):
            return
        pairs = self._row_samples(rows, which)
        ends = unique_sorted(pairs.ravel())
        starts = ends[np.concatenate([[0], np.flatnonzero(np.diff(ends) > STRETCH_GAP) + 1])]
        stretch = np.searchsorted(starts, pairs[:, 0], side="right").tolist()
        # each stretch's first row, in row order, up to PREFETCH of them (in Python
        # numbers: np.unique's sort and its wrapper cost more for these few rows)
        seen: set = set()
        first = []
        for r, s in enumerate(stretch):
            if s not in seen:
                seen.add(s)
                first.append(r)
                if len(first) == active_set.PREFETCH:
                    break
        samples = pairs[first].ravel()
        room = min(GREEN_BUDGET // self.n - self.stored, PREFETCH_NUMBERS // self.n)
        new = samples[self._slot[samples] < 0][: max(room, 0)]
        if len(new):
            self._add_green(unique_sorted(new))

    def _row_samples(self, rows, which):
        """The two samples ``(K, 2)`` of each row, an all-zero half on its other half's."""
        d = self.d
        if len(which) == 1:  # (a rise's row: the same in Python numbers, a third of the cost)
            k = int(which[0])
            c, v = rows.cols[k].tolist(), rows.vals[k].tolist()
            i, j = c[0] // d, c[d] // d
            return np.array([[i if any(v[:d]) else j, j if any(v[d:]) else i]], np.intp)
        cols, vals = rows.cols[which], rows.vals[which]
        samples = cols[:, ::d] // d
        # whether each half has a nonzero value: coordinate c of both halves is
        # nz[:, c::d] (an or over d slices, not a reduction over a length-2 axis)
        nz = vals != 0
        on = nz[:, ::d]
        for c in range(1, d):
            on = on | nz[:, c::d]
        return np.where(on, samples, samples[:, ::-1])

    def solve_rows(self, rows, which) -> np.ndarray:
        """``H^-1 c_k`` (n d, len(which)) for the rows ``which``, from the kept Green's
        columns each time (a gather and a small batched product: cheaper than keying a
        cache by the rows' bytes, and the same bits)."""
        return self.row_columns(rows, np.asarray(which, np.intp))

    def solve_row(self, rows, k: int) -> np.ndarray:
        """:meth:`row_columns` of the one row ``k`` (n d,), from its samples' Green's
        columns and its halves in Python numbers (a rise's row: the batched gather and
        product cost several times more for one row)."""
        n, d = self.n, self.d
        c, half = rows.cols[k].tolist(), rows.vals[k].tolist()
        # (sample, values) of each half that is not all zero
        terms = [(c[at] // d, half[at:at + d]) for at in (0, d) if any(half[at:at + d])]
        if not terms:
            return np.zeros(n * d)
        slot = self._slot
        at = [int(slot[s]) for s, _ in terms]
        if min(at) < 0:
            self.green_rows(np.array([s for s, _ in terms], np.intp))  # solved for, kept
            at = [int(slot[s]) for s, _ in terms]
        # one product (n, 1 or 2) @ (1 or 2, d) by BLAS: numpy's broadcast products with
        # an inner length of d cost several times more (one column: a slice of the store,
        # no gather)
        G = self._store[at[0]: at[0] + 1] if len(at) == 1 else self._store[at]
        W = np.array([w for _, w in terms]) * 0.5
        return np.dot(G.T, W).ravel()

    def row_columns(self, rows, which: np.ndarray) -> np.ndarray:
        """``H^-1 c_k`` from the Green's columns of the rows' samples.

        Every row here is laid out as :func:`active_set.pair_rows` lays it
        (sample ``i``'s coordinates, then sample ``j``'s; :class:`LaplacianQP`
        builds no other), so ``H^-1 c = 1/2 (A^-1 e_i v_i^T + A^-1 e_j v_j^T)``.
        A half of a row that is all zero (a held sample) takes the other
        half's sample: no Green's column of a held sample is solved for.
        """
        n, d = self.n, self.d
        vals = rows.vals[which]
        K = len(vals)
        G = self.green_rows(self._row_samples(rows, which).ravel()).reshape(K, 2, n)
        W = (0.5 * vals).reshape(K, 2, d)
        # (n, 2) @ (2, d) for each row by BLAS (numpy's batched product of these
        # shapes, and its broadcast products with an inner length of d, cost several
        # times more)
        out = np.empty((K, n, d))
        for k in range(K):
            np.dot(G[k].T, W[k], out=out[k])
        return out.reshape(K, n * d).T

    def unit_columns(self, index: int, d: int) -> np.ndarray:
        """``H^-1 E^T`` (n d, d), ``E`` the coordinates of the free sample ``index``
        (kept: they depend on the factor only; not to be changed in place)."""
        out = self._units.get(index)
        if out is None:
            g = 0.5 * self.green_rows(np.array([index]))[0]
            out = np.zeros((self.n * d, d))
            for c in range(d):  # (a broadcast assignment costs several times more)
                out[c::d, c] = g
            self._units[index] = out
        return out

    def times_abs(self, u: np.ndarray) -> np.ndarray:
        """``2 (|L|^T |L| + W) u`` (the identity on the held samples): a bound of the
        rounding of :meth:`times` in units of eps, for ``u >= 0``; computed as :meth:`times`
        computes ``H u``, with the coefficients' absolute values (numpy only: no BLAS
        module is loaded for it)."""
        U = u.reshape(self.n, self.d)
        _, _, held, dropped, soft = self._times_terms()
        a1, b0 = self._abs_terms()
        Z = U.copy()
        Z[held] = 0.0
        s = Z.copy()                      # |L| z (rows not kept: 0)
        s[1:] += a1 * Z[:-1]
        s[:-1] += b0 * Z[1:]
        if len(dropped):
            s[dropped] = 0.0
        out = s.copy()                    # |L|^T s
        out[:-1] += a1 * s[1:]
        out[1:] += b0 * s[:-1]
        if soft is not None:
            out += soft * Z
        out *= 2.0
        out[held] = U[held]
        return out.ravel()

    def _abs_terms(self):
        """The absolute values of :meth:`_times_terms`' coefficient columns, computed once."""
        terms = self.__dict__.get("_abs")
        if terms is None:
            a1, b0 = self._times_terms()[:2]
            terms = self._abs = (np.abs(a1), np.abs(b0))
        return terms

    def _times_terms(self):
        """What :meth:`times` uses, computed once: the coefficients (each repeated over the
        ``d`` coordinates: numpy's broadcast products with an inner length of ``d`` cost
        several times more than products of equal shapes), the held samples and the rows
        not kept (as indices), the soft weights (None: all 0)."""
        terms = self.__dict__.get("_terms")
        if terms is None:
            d = self.d

            def spread(c):
                return np.repeat(c, d).reshape(len(c), d)

            soft = spread(self.w) if np.any(self.w) else None
            terms = self._terms = (spread(self.a[1:]), spread(self.b[:-1]),
                                   np.flatnonzero(self.held), np.flatnonzero(~self.rows), soft)
        return terms

    def _lt_l(self, x: np.ndarray) -> np.ndarray:
        """``L^T (L x)`` (rows not kept give 0) for ``x`` (n, d): the numbers of
        ``_apply_lt(_apply_l(x))``, with :meth:`_times_terms`' coefficients spread over
        the coordinates (their broadcasts over ``d`` cost several times more)."""
        a1, b0, _, dropped, _ = self._times_terms()
        s = x.copy()                      # L x
        s[1:] -= a1 * x[:-1]
        s[:-1] -= b0 * x[1:]
        if len(dropped):
            s[dropped] = 0.0
        out = s.copy()                    # L^T s
        out[:-1] -= a1 * s[1:]
        out[1:] -= b0 * s[:-1]
        return out

    def times(self, u: np.ndarray) -> np.ndarray:
        """``H u`` with the operator itself: ``2 (L^T (L z) + W z)``, ``z`` the step on the
        free samples (the residuals of the KKT refinement: ``L z`` is a second difference,
        computed before the products that cancel), the identity on the held ones."""
        U = u.reshape(self.n, self.d)
        _, _, held, _, soft = self._times_terms()
        Z = U.copy()
        Z[held] = 0.0
        out = self._lt_l(Z)
        if soft is not None:
            out += soft * Z
        out *= 2.0
        out[held] = U[held]
        return out.ravel()


class OnSamples(active_set.Factor):
    """:class:`LaplacianFactor` seen on the samples the rows touch (``samples``, sorted).

    The active set's rows, columns and step live on those samples only (the
    rows' columns ``H^-1 c_k`` there from the Green's function's entries,
    :class:`green.Semiseparable`: a number per touched sample, no pass over
    the path), so a working-set change costs the rows' samples, not the path.
    The whole step is needed only for the KKT refinement, which works on the
    whole problem (:meth:`refine_kkt`): ``u = u0 + H^-1 C_W^T y`` by one solve,
    then refined with ``H`` itself as :func:`active_set.refine` does, its
    correction by two solves (no column of a working row over the path).
    """

    settle = LaplacianFactor.settle
    rough_signs = LaplacianFactor.rough_signs
    # on the touched samples (``n`` of them here): the same code as on the path
    _row_samples = LaplacianFactor._row_samples
    row_columns = LaplacianFactor.row_columns
    unit_columns = LaplacianFactor.unit_columns
    #: The step here is the refined unconstrained step (:meth:`LaplacianFactor.refine_step`)
    #: plus the rows' columns from the Green's entries, both at about 1e-12 of their size
    #: (the banded solves' ``eps cond(L)``, 1e-6 at n = 1e6, is the default's reason): a
    #: point that misses a row by more is not refined before the method goes on.
    far = 1e-9

    def __init__(self, full: LaplacianFactor, semi: green.Semiseparable, samples: np.ndarray):
        d = full.d
        self.full, self.semi, self.d = full, semi, d
        self.samples = samples
        self.n = len(samples)
        self.index = (samples[:, None] * d + np.arange(d)).ravel()  # unknowns on the path
        self.step = full.step[self.index]
        place = semi.tri.place[samples]
        self._free = np.flatnonzero(place >= 0)       # the touched samples that are free
        self._targets = semi.on(place[self._free])
        self._place = place
        self.columns = Columns(ROW_NUMBERS)
        self._green = Columns(ROW_NUMBERS)
        self._units: dict[int, np.ndarray] = {}
        self._out: np.ndarray | None = None           # the last refined step, here
        self._whole: np.ndarray | None = None         # and on the whole path

    def green_rows(self, at: np.ndarray) -> np.ndarray:
        """``A^-1 e_s`` on the touched samples (len(at), m) for the touched samples ``at``
        (positions in ``samples``; a held one gives zeros)."""
        at = np.asarray(at, np.intp)
        new = [int(c) for c in unique_sorted(at) if int(c) not in self._green]
        if new:
            new_at = np.array(new, np.intp)
            out = np.zeros((len(new), self.n))
            free = self._place[new_at] >= 0
            if free.any():
                out[np.flatnonzero(free)[:, None], self._free[None, :]] = \
                    self._targets.columns(self._place[new_at[free]]).T
            for r, c in enumerate(new):
                self._green.put(c, out[r])
        keys = at.tolist()
        found = self._green.take(keys)
        self._green.trim(len(set(keys)))
        return np.array(found) if len(found) else np.zeros((0, self.n))

    def solve_rows(self, rows, which: np.ndarray) -> np.ndarray:
        return solve_rows_within(self, rows, which)

    def _forces(self, cols, vals, y) -> np.ndarray:
        return np.bincount(cols.ravel(), (vals * y[:, None]).ravel(), len(self.full.step))

    def whole(self, rows, work, u: np.ndarray | None, y: np.ndarray) -> np.ndarray:
        """The step on the whole path of the result ``(u, y)`` of the rows ``work``."""
        if u is not None and u is self._out and self._whole is not None:
            return self._whole
        if not len(work):
            return self.full.step.copy()
        cols = self.index[rows.cols[work]]
        return self.full.step + self.full.solve(self._forces(cols, rows.vals[work], y))

    def refine_kkt(self, rows, work, u, y, rounds: int = 3):
        """:func:`active_set.refine` on the whole problem; the refined step here."""
        full = self.full
        work = np.asarray(work, np.intp)
        vals = rows.vals[work]
        cols = self.index[rows.cols[work]]
        Zw = self.solve_rows(rows, work)
        S = np.einsum("aw,awb->ab", vals, Zw[rows.cols[work]])
        rhs = rows.rhs[work]
        y = np.array(y, dtype=float)
        uf = self.whole(rows, work, None, y)
        for done in range(rounds):
            r1 = -full.grad - full.times(uf) + self._forces(cols, vals, y)
            r2 = rhs - np.einsum("aw,aw->a", vals, uf[cols])
            # (the first round's step carries the lift's solve: never at rounding)
            if done and active_set._at_rounding(full, cols, vals, uf, y, r1, r2, rhs):
                break
            du0 = full.solve(r1)
            dy = active_set.solve_small(S, r2 - np.einsum("aw,aw->a", vals, du0[cols]))
            du = du0 + full.solve(self._forces(cols, vals, dy))
            uf = uf + du
            y = y + dy
            if float(abs(du).max()) <= self.settle * float(abs(uf).max()):
                break
        self._whole, self._out = uf, uf[self.index]
        return self._out, y


def _codes(halfspaces) -> np.ndarray:
    """A code per half-space row that names it across linearisations.

    ``2 i`` for a row on sample ``i`` (or on a segment at its end ``i``),
    ``2 i + 1`` for one inside the segment ``i -> i + 1``.
    """
    index = np.asarray(halfspaces.index, np.intp)
    t = np.zeros(len(index)) if halfspaces.t is None else halfspaces.t
    other = index if halfspaces.other is None else np.asarray(halfspaces.other, np.intp)
    sample = (t == 0) | (other == index) | (t == 1)
    at = np.where((t == 1) & (other != index), other, index)
    return np.where(sample, 2 * at, 2 * index + 1)


class LaplacianQP:
    """One problem's factor and convex rows, built once; :meth:`solve` per set of half-spaces."""

    def __init__(self, problem):
        n, d = problem.reference.shape
        self.problem = problem
        self.n, self.d = n, d
        held = np.zeros(n, dtype=bool)
        held[np.asarray(problem.fixed, np.intp)] = True
        self.held_samples = held
        self.held = np.repeat(held, d)
        self.unknowns = int(np.count_nonzero(~self.held))
        self.base = np.array(problem.reference, dtype=float)
        if len(problem.fixed):
            self.base[problem.fixed] = problem.fixed_targets
        self.factor = LaplacianFactor(problem, self.base, held)
        self.convex, self.balls = active_set.step_rows(problem, self.base, self.held)
        # column by column (np.ptp's reduction over samples costs 8 times more; the same
        # value: maxima and minima are exact)
        extent = max(float(c.max() - c.min()) for c in self.base.T) if n > 1 else 1.0
        self.tol = 1e-14 * max(extent, 1e-300)
        self.normals: dict[int, np.ndarray] = {}  # each ball's tangent at the last optimum

    def solve(self, halfspaces=None, warm=None):
        """``(points, info)`` or None when the active set gives up.

        ``warm``: the ``info["working"]`` of an earlier solve (row codes: a
        convex row ``k`` is ``-1 - k``, a half-space row :func:`_codes`).
        """
        convex = self.convex
        first = len(convex.rhs)
        self.factor.columns.clear()  # the last solve's rows (re-linearised since)
        codes = -1 - np.arange(first)
        if halfspaces is not None and len(halfspaces.index):
            # No repeats to remove: a repeated row is met once its twin is tight. (The
            # join's arrays are new: the convex rows are not changed in place.)
            rows = convex.join(active_set.halfspace_rows(halfspaces, self.base, self.held))
            codes = np.concatenate([codes, _codes(halfspaces)])
        else:
            rows = active_set.Rows(convex.cols.copy(), convex.vals.copy(), convex.rhs.copy(),
                                   convex.equal.copy())
        balls = [active_set.BallRow(b.row, b.index, b.offset, b.radius) for b in self.balls]
        start: list = []
        if warm is not None and len(warm):
            # the first row of each code the last working set held
            for code in sorted({int(c) for c in warm}):
                found = np.flatnonzero(codes == code)
                if len(found):
                    start.append(int(found[0]))
        for b in balls:
            if b.row in start and b.row in self.normals:
                b.place(rows, self.normals[b.row])
        semi = self.factor.semiseparable()
        factor: active_set.Factor = self.factor
        if semi is not None:
            # the active set on the samples the rows touch (OnSamples)
            d = self.d
            samples = unique_sorted(np.concatenate([rows.cols.ravel() // d,
                                                    [b.index for b in balls]]).astype(np.intp))
            at = np.full(self.n, -1, np.intp)
            at[samples] = np.arange(len(samples))
            rows = active_set.Rows(at[rows.cols // d] * d + rows.cols % d, rows.vals,
                                   rows.rhs, rows.equal)
            factor = OnSamples(self.factor, semi, samples)
            balls = [dataclasses.replace(b, index=int(at[b.index])) for b in balls]
        found = active_set.kkt(factor, rows, self.tol, start, balls)
        if found is None:
            return None
        u, work, y = found
        if isinstance(factor, OnSamples):
            u = factor.whole(rows, np.asarray(work, np.intp), u, y)
        d = self.d
        self.normals = {b.row: -rows.vals[b.row, :d].copy() for b in balls
                        if np.any(rows.vals[b.row, :d])}
        points = self.base + u.reshape(self.n, d)
        if len(self.problem.fixed):
            points[self.problem.fixed] = self.problem.fixed_targets
        if not np.isfinite(points).all():
            return None
        return points, self._info(rows, work, y, codes, first)

    def _info(self, rows, work, y, codes, first):
        work = np.asarray(work, np.intp)
        m = len(codes) - first
        duals = np.zeros(m)
        hs = (work >= first) & (work < first + m)  # (beyond: the balls' old tangents)
        duals[work[hs] - first] = np.maximum(y[hs], 0.0)
        working = codes[work[work < first + m]]
        return {"iterations": 0, "status": "Solved", "solver": SOLVER,
                "halfspace_duals": duals, "working": working, "rows": len(rows.rhs),
                "unknowns": self.unknowns, "working_rows": work, "working_y": np.asarray(y),
                "first": first}


def supported(problem) -> bool:
    """Whether :func:`solve` takes the problem (else the interior-point method does)."""
    n = len(problem.reference)
    if problem.closed or n < 3 or problem.reference.size > MAX_UNKNOWNS:
        return False
    held = np.zeros(n, dtype=bool)
    held[np.asarray(problem.fixed, np.intp)] = True
    # the held and soft samples, each once
    anchors = int(np.count_nonzero(held)) if not len(problem.soft) else len(unique_sorted(
        np.concatenate([np.flatnonzero(held), np.asarray(problem.soft, np.intp)])))
    rows = np.asarray(problem.rows, dtype=bool)
    if anchors < (1 if rows[0] and rows[-1] else 2):
        return False  # L^T L is singular without the constraints
    if any(held[b.index] for b in problem.balls) or any(held[r.index]
                                                         for r in problem.regions):
        return False
    if any(b.radius <= 0 for b in problem.balls) or any(
            np.any(r.lo >= r.hi) for r in problem.regions):
        return False  # no interior: the interior-point method's equality rows
    if any(held[dr.index] and held[(dr.index + 1) % n] for dr in problem.directions):
        return False
    bounds = problem.bounds
    if bounds is None:
        return True
    targets = np.asarray(problem.fixed_targets if len(problem.fixed) else np.zeros((0, 1)))
    return not (np.any(bounds.lo >= bounds.hi) or np.any(targets < bounds.lo)
                or np.any(targets > bounds.hi))


def solve(problem, halfspaces=None, warm=None):
    """``(points, info)`` of the problem by the active-set method, or None (see the module).

    ``warm``: the ``info["working"]`` of an earlier solve of the same
    problem with other half-spaces. The factor and the convex rows are kept
    on the problem object (not to be changed in place once solved). On one
    BLAS thread (:mod:`laptraj.solvers.blas_threads`).
    """
    from laptraj.solvers.blas_threads import one_blas_thread

    with one_blas_thread():
        return _solve(problem, halfspaces, warm)


def _solve(problem, halfspaces, warm):
    qp = problem.__dict__.get("_active")
    if qp is None:
        if not supported(problem):
            return None
        try:
            qp = LaplacianQP(problem)
        except np.linalg.LinAlgError:
            return None
        problem.__dict__["_active"] = qp
    try:
        return qp.solve(halfspaces, warm)
    except np.linalg.LinAlgError:
        return None
