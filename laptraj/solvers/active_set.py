"""An exact dual active-set QP on a banded Cholesky factor (Goldfarb and Idnani).

Minimises a strictly convex quadratic model ``1/2 u^T H u + g^T u`` (``H``
banded, factored once: :class:`Factor`) over linear rows
``c_k . u >= b_k`` (or ``= b_k``) that each touch at most two samples
(:class:`Rows`), and over tolerance balls held on their spheres by Newton's
method (:class:`BallRow`). :func:`solve` is Goldfarb and Idnani's dual
method from the unconstrained step ``u0 = -H^-1 g``: the most violated row
joins the working set, one at a time, each step keeping the working rows
tight and stationarity exact (:func:`raise_row`), until every row is met;
each row costs one banded solve and the working set stays small. It ends
at the QP's KKT point or gives up (None) on infeasible or dependent rows,
when the caller falls back to an interior-point method.

:func:`step_rows` compiles a constraint system (tolerance balls, regions,
bounds, directions and linearised obstacles) into such rows in the step
from given points, held samples dropped.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from laptraj._records import record
from laptraj.solvers.lapack import blas as _blas
from laptraj.solvers.lapack import lapack as _lapack

#: Changes of the working set an active-set solve may make, beyond four per
#: row the unconstrained step violates, before it gives the step up.
MAX_CHANGES = 60

#: Stretches of violated rows whose first rows' columns a cold start prepares at once
#: (:meth:`Factor.prefetch`).
PREFETCH = 16

#: Rounds of moving the balls' rows to their tangents an active-set solve
#: may make. Each one that finds the working set's point off a contact sends
#: it on: the contact slides while the ball's tangent moves, about
#: ``log n`` rounds (up to 8 at n = 5e5 on the constraints benchmark's edit,
#: where a limit of 6 gave the QP up to the interior-point method).
BALL_ROUNDS = 40

#: A row violated by more than this fraction of its terms' size is violated whatever the
#: KKT refinement changes (:func:`_far_outside`).
FAR = 1e-6

#: The unit roundoff of float64 (numpy's ``finfo`` looked up once).
EPS = float(np.finfo(float).eps)

#: A working row's multiplier below ``-ROUGH`` times the largest one before
#: the KKT refinement leaves the working set without it (a factor with
#: ``rough_signs``: well conditioned, the refinement's corrections are at
#: rounding level); nearer 0, the sign is judged after refinement.
ROUGH = 1e-6

#: A rise over a working set of more than this many rows solves the working rows' Schur
#: complement by its Cholesky factor, bordered as rows join (two triangular solves a
#: change instead of an LU of the whole complement: with hundreds of direction rows the
#: LUs made the solve's time grow as the fourth power of their number); smaller ones by
#: :func:`solve_small`.
SCHUR_CHOLESKY = 96


def solve_small(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``A^-1 b`` for a small dense ``A`` (LAPACK's ``dgesv``: LU with partial pivoting,
    as ``np.linalg.solve``, without its per-call overhead); LinAlgError if singular."""
    _, _, x, info = _lapack().dgesv(A, b)
    if info != 0:
        raise np.linalg.LinAlgError("singular matrix")
    return x


def cholesky_small(S: np.ndarray) -> np.ndarray:
    """The lower Cholesky factor of a small dense ``S`` (``dpotrf``); LinAlgError if
    ``S`` is not positive definite."""
    L, info = _lapack().dpotrf(S, lower=1)
    if info != 0:
        raise np.linalg.LinAlgError("matrix is not positive definite")
    return L


def _schur_solve(S: np.ndarray, q: np.ndarray, L):
    """``(S^-1 q, L)``: by ``L``, the lower Cholesky factor of ``S`` (factored here when
    None); by :func:`solve_small` (and ``L`` None) where ``S`` has no Cholesky factor."""
    if L is None:
        try:
            L = cholesky_small(S)
        except np.linalg.LinAlgError:
            return solve_small(S, q), None
    x, _ = _lapack().dpotrs(L, q[:, None], lower=1)
    return x[:, 0], L

@record
class Rows:
    """Linear rows ``vals . u[cols] >= rhs`` (``= rhs`` where ``equal``) in the step ``u``.

    ``u`` is the step (n d,), sample-major; every row touches at most two
    samples (``cols``, ``vals``: (m, 2 d); unused entries have value 0).
    """

    cols: np.ndarray
    vals: np.ndarray
    rhs: np.ndarray
    equal: np.ndarray

    @classmethod
    def empty(cls, d: int) -> Rows:
        return cls(np.zeros((0, 2 * d), np.intp), np.zeros((0, 2 * d)), np.zeros(0),
                   np.zeros(0, dtype=bool))

    def join(self, *others: Rows) -> Rows:
        parts = (self, *others)
        return Rows(*(np.concatenate([getattr(p, f) for p in parts])
                       for f in ("cols", "vals", "rhs", "equal")))

    def unique(self) -> Rows:
        """The rows without repeats (the same row once, with its largest right-hand side).

        A segment's row with its nearest point at an end is that end's row.
        """
        return self.unique_groups()[0]

    def unique_groups(self) -> tuple[Rows, np.ndarray]:
        """:meth:`unique` and the unique row of each row (``group``, (m,))."""
        if not len(self.rhs):
            return self, np.zeros(0, np.intp)
        zero = self.vals == 0
        order = np.argsort(np.where(zero, np.iinfo(np.intp).max, self.cols), axis=1,
                           kind="stable")
        at = np.arange(len(order))[:, None]
        cols = np.where(zero, 0, self.cols)[at, order]
        vals = self.vals[at, order]
        key = np.concatenate([cols.astype(float), vals, self.equal[:, None]], axis=1)
        # np.unique(key, axis=0, return_index=True, return_inverse=True), by a stable
        # lexicographic sort (the same first rows and groups, a third of its cost)
        ranked = np.lexsort(key.T[::-1])
        sorted_key = key[ranked]
        starts = np.ones(len(ranked), dtype=bool)
        np.any(sorted_key[1:] != sorted_key[:-1], axis=1, out=starts[1:])
        first = ranked[starts]
        group = np.empty(len(ranked), np.intp)
        group[ranked] = np.cumsum(starts) - 1
        rhs = np.full(len(first), -np.inf)
        np.maximum.at(rhs, group, self.rhs)
        return Rows(cols[first], vals[first], rhs, self.equal[first]), group

    def append(self, k: int) -> None:
        """Append a copy of row ``k`` (in place)."""
        self.cols = np.concatenate([self.cols, self.cols[k: k + 1]])
        self.vals = np.concatenate([self.vals, self.vals[k: k + 1]])
        self.rhs = np.concatenate([self.rhs, self.rhs[k: k + 1]])
        self.equal = np.concatenate([self.equal, self.equal[k: k + 1]])

    def values(self, u: np.ndarray) -> np.ndarray:
        """``vals . u[cols]`` of every row."""
        return np.einsum("mw,mw->m", self.vals, u[self.cols])


def pair_rows(i, j, a, b, rhs, d, held, equal=False) -> Rows:
    """Rows ``a[k] . u_{i[k]} + b[k] . u_{j[k]} >= rhs[k]``; held unknowns dropped (u = 0)."""
    i, j = np.asarray(i, np.intp), np.asarray(j, np.intp)
    # sample i's d columns, then sample j's (numpy's broadcast sums with an inner length
    # of d cost several times more than these whole-array steps)
    cols = np.repeat(np.stack([i, j], axis=1) * d, d, axis=1)
    for c in range(1, d):
        cols[:, c::d] += c
    vals = np.concatenate([np.asarray(a, float), np.asarray(b, float)], axis=1)
    vals = np.where(held[cols], 0.0, vals)
    return Rows(cols, vals, np.asarray(rhs, float), np.full(len(rhs), equal))


def halfspace_rows(hs, points, held) -> Rows:
    """The half-spaces ``n . ((1 - t) p_i + t p_j) >= h`` as rows in the step from ``points``."""
    d = points.shape[1]
    other = hs.index if hs.other is None else hs.other
    t = np.zeros(len(hs.index)) if hs.t is None else hs.t
    rhs = hs.offsets - np.einsum("ij,ij->i", hs.normals, hs.points(points))
    return pair_rows(hs.index, other, (1 - t)[:, None] * hs.normals, t[:, None] * hs.normals,
                      rhs, d, held)


def convex_rows(system, points, held) -> Rows:
    """Regions, bounds and directions as rows in the step from ``points`` (exact: linear)."""
    n, d = points.shape
    parts = []
    eye = np.eye(d)
    if system.regions:
        # each region (one sample) its lower rows, then its upper ones, in pair_rows' layout
        # (the sample's d columns twice), built from Python numbers: the array steps cost
        # more for these few rows (the same values; a held sample's rows are all zero,
        # dropped below)
        cols, vals, rhs = [], [], []
        for region in system.regions:
            sample = int(region.index)
            on = not held[sample * d]
            p = points[sample].tolist()
            at = [sample * d + c for c in range(d)] * 2
            for sign, bound in ((1.0, region.lo), (-1.0, region.hi)):
                for c, (pc, bc) in enumerate(zip(p, np.asarray(bound, float).tolist(),
                                                 strict=True)):
                    cols.append(at)
                    # (the upper rows' other entries -0.0, as -I has them)
                    row = ([0.0 * sign] * d if on else [0.0] * d) + [0.0] * d
                    if on:
                        row[c] = sign
                    vals.append(row)
                    rhs.append(bc - pc if sign > 0 else pc - bc)
        parts.append(Rows(np.array(cols, np.intp), np.array(vals), np.array(rhs),
                          np.zeros(len(rhs), dtype=bool)))
    boxes = []
    if system.bounds is not None:
        boxes.append((np.arange(n), system.bounds.lo, system.bounds.hi))
    for idx, lo, hi in boxes:
        # a box's lower rows, then its upper ones, in one call
        i = np.repeat(idx, d)
        e = np.tile(eye, (len(idx), 1))
        p = points[idx].ravel()
        ii = np.concatenate([i, i])
        parts.append(pair_rows(ii, ii, np.concatenate([e, -e]), np.zeros((len(ii), d)),
                               np.concatenate([np.tile(lo, len(idx)) - p,
                                               p - np.tile(hi, len(idx))]), d, held))
    for dr in system.directions:
        i, j = dr.index, (dr.index + 1) % n
        w = points[j] - points[i]
        basis = complement_of(dr.unit)  # (d, d - 1)
        a = np.vstack([basis.T, dr.unit[None]])
        ones = np.ones(d, np.intp)
        rows = pair_rows(i * ones, j * ones, -a, a, -(a @ w), d, held)
        rows.equal[: d - 1] = True
        parts.append(rows)
    out = (parts[0].join(*parts[1:]) if len(parts) > 1 else parts[0]) if parts \
        else Rows.empty(d)
    keep = np.any(out.vals != 0, axis=1)  # a row on held samples only is met as it stands
    if keep.all():
        return out
    return Rows(out.cols[keep], out.vals[keep], out.rhs[keep], out.equal[keep])


def step_rows(system, points, held, halfspaces=None):
    """Every constraint's rows in the step from ``points`` and the balls' rows ``(rows, balls)``.

    Regions, bounds and directions exactly (:func:`convex_rows`), each
    tolerance ball on a free sample by its tangent at ``points``
    (:class:`BallRow`), and the obstacles' ``halfspaces``, without repeats.
    """
    d = points.shape[1]
    rows = convex_rows(system, points, held)
    balls = []
    free = [ball for ball in system.balls if not held[ball.index * d]]
    if free:  # one row each (placed below), joined at once
        first = len(rows.rhs)
        # pair_rows' layout (the sample's d columns twice; values 0 until placed), built
        # from Python numbers: its array steps cost more for these few rows
        cols = [[ball.index * d + c for c in range(d)] * 2 for ball in free]
        rows = rows.join(Rows(np.array(cols, np.intp), np.zeros((len(free), 2 * d)),
                              np.zeros(len(free)), np.zeros(len(free), dtype=bool)))
    for k, ball in enumerate(free):
        off = points[ball.index] - ball.center
        length = math.sqrt(float(off @ off))  # (np.linalg.norm's sum, without its wrapper)
        balls.append(BallRow(first + k, ball.index, off, ball.radius))
        balls[-1].place(rows, off / length if length > 0 else np.eye(d)[0])
    if halfspaces is not None:
        rows = rows.join(halfspace_rows(halfspaces, points, held).unique())
    return rows, balls


def complement_of(u: np.ndarray) -> np.ndarray:
    """An orthonormal basis ``(d, d - 1)`` of the directions perpendicular to ``u``."""
    d = len(u)
    q, _ = np.linalg.qr(np.column_stack([u, np.eye(d)]))
    return q[:, 1:d]


class Factor:
    """The damped model ``H = A + lambda D`` (band ``band`` of bandwidth ``width``, the
    damping ``shift``, gradient ``grad``), its banded Cholesky factor and the
    unconstrained ``step``; solves with ``H`` cached by row.

    ``settle``: a relative size of a refinement correction below which
    :func:`refine` stops early (0: it makes all its rounds). ``rough_signs``:
    whether :func:`held_exactly` may drop a clearly negative multiplier's row
    before refining (``ROUGH``). ``rounding_first``: whether an unrefined
    solution may already be at rounding (:func:`refine` tests it before its
    first correction). ``far``: the :func:`_far_outside` fraction of a row's
    terms beyond which it is violated whatever a refinement changes."""

    settle = 0.0
    rough_signs = False
    rounding_first = True
    far = FAR

    def __init__(self, factor: np.ndarray, step: np.ndarray, band, width: int, shift, grad):
        self.factor, self.step = factor, step
        self.band, self.width, self.shift, self.grad = band, width, shift, grad
        self.columns: dict[bytes, np.ndarray] = {}
        self.abs_band: np.ndarray | None = None

    def times(self, u: np.ndarray) -> np.ndarray:
        """``H u`` (exact to rounding: the band itself, not the factor)."""
        blas = _blas()

        return blas.dsbmv(self.width, 1.0, self.band, u) + self.shift * u

    def times_abs(self, u: np.ndarray) -> np.ndarray:
        """``|H| u`` (entrywise absolute values of the band and the damping)."""
        blas = _blas()

        if self.abs_band is None:
            self.abs_band = np.abs(self.band)
        return blas.dsbmv(self.width, 1.0, self.abs_band, u) + np.abs(self.shift) * u

    def prefetch(self, rows: Rows, which: np.ndarray) -> None:
        """Prepare for :meth:`solve_rows` of the rows likely to join a cold start first
        (``which``: the violated rows, the most violated first; here: nothing)."""

    def solve_many(self, rhs: np.ndarray) -> np.ndarray:
        """``H^-1 R`` for the columns of ``R`` (n d, k), Fortran order."""
        lapack = _lapack()

        z, info = lapack.dpbtrs(self.factor, rhs)
        if info != 0:
            raise np.linalg.LinAlgError("dpbtrs failed")
        return z

    def solve(self, v: np.ndarray) -> np.ndarray:
        """``H^-1 v``."""
        return self.solve_many(v[:, None])[:, 0]

    def unit_columns(self, index: int, d: int) -> np.ndarray:
        """``H^-1 E^T`` (n d, d), ``E`` the coordinates of sample ``index``."""
        key = b"unit" + index.to_bytes(8, "little")
        if key not in self.columns:
            rhs = np.zeros((len(self.step), d), order="F")
            rhs[index * d + np.arange(d), np.arange(d)] = 1.0
            self.columns[key] = self.solve_many(rhs)
        return self.columns[key]

    def solve_rows(self, rows: Rows, which: np.ndarray) -> np.ndarray:
        """``H^-1 c_k`` (n d, len(which)) for the rows ``which`` (cached by row)."""
        keys = row_keys(rows, which)
        columns = self.columns
        missing = [a for a, key in enumerate(keys) if key not in columns]
        if missing:
            z = self.row_columns(rows, np.asarray(which, np.intp)[missing])
            for col, a in enumerate(missing):
                columns[keys[a]] = z[:, col]
        if len(keys) == 1:
            return columns[keys[0]][:, None]
        out = np.empty((len(keys), len(self.step)))
        for col, key in enumerate(keys):
            out[col] = columns[key]
        return out.T

    def solve_row(self, rows: Rows, k: int) -> np.ndarray:
        """``H^-1 c_k`` (n d,) of the one row ``k`` (:meth:`solve_rows`' column)."""
        return self.solve_rows(rows, np.array([k]))[:, 0]

    def row_columns(self, rows: Rows, which: np.ndarray) -> np.ndarray:
        """``H^-1 c_k`` (n d, len(which)) computed afresh."""
        rhs = np.zeros((len(self.step), len(which)), order="F")
        for col, k in enumerate(which):
            np.add.at(rhs[:, col], rows.cols[k], rows.vals[k])
        return self.solve_many(rhs)


def row_keys(rows: Rows, which) -> list[bytes]:
    """One bytes key per row of ``which``: its columns and values."""
    which = np.asarray(which, np.intp)
    raw = np.concatenate([rows.cols[which], rows.vals[which].view(np.intp)], axis=1).tobytes()
    width = len(raw) // max(len(which), 1)
    return [raw[a * width: (a + 1) * width] for a in range(len(which))]


@record(frozen=True)
class BallRow:
    """A tolerance ball in the active set: its tangent row ``row`` (moved along), the
    sample ``index``, ``offset = p_i - c`` at the iterate and the ``radius``."""

    row: int
    index: int
    offset: np.ndarray
    radius: float
    #: Rows that are earlier tangents of this ball (cuts, :func:`balls_outside`).
    cuts: list = dataclasses.field(default_factory=list, compare=False)

    def place(self, rows: Rows, normal: np.ndarray) -> None:
        """Make the row the tangent plane at the ball's point along ``normal`` (unit)."""
        d = len(normal)
        rows.vals[self.row, :d] = -normal
        rows.vals[self.row, d:] = 0.0
        rows.rhs[self.row] = float(normal @ self.offset) - self.radius


def equality_solve(factor: Factor, rows: Rows, work: np.ndarray, balls=(), refined=True,
                   known=None, columns=None):
    """The model's minimiser with the rows ``work`` held as equalities; ``(u, y)``.

    ``u = u0 + Z y`` with ``Z = H^-1 C_W^T`` and ``(C_W Z) y = b_W - C_W u0``
    (``u0`` the unconstrained step): the KKT conditions ``H u + g = C_W^T y``.
    A ball whose tangent row is held is then held on its sphere exactly
    (:func:`on_spheres`). At small damping ``H`` is nearly singular along
    the motions the objective does not see (relaxed ARAP, eq 21), so ``u0`` and ``Z y``
    cancel: the KKT residuals, computed with ``H`` itself, are corrected by
    iterative refinement (``refined``; else :func:`refine` is the caller's).
    ``known``: ``(Z, S)`` of these rows when already at hand (the last rise's);
    ``columns``: a list, given the rows' ``Z`` at the result (their balls' rows moved).
    Raises LinAlgError when the rows are (numerically) dependent.
    """
    u0 = factor.step
    if not len(work):
        return u0, np.zeros(0)
    cols, vals = rows.cols[work], rows.vals[work]
    if known is not None:
        Z, S = known
    else:
        Z = factor.solve_rows(rows, work)
        S = np.einsum("aw,awb->ab", vals, Z[cols])
    S = 0.5 * (S + S.T)
    L = cholesky_small(S)
    if min(L.diagonal().tolist()) ** 2 <= 1e-13 * max(S.diagonal().tolist()):
        raise np.linalg.LinAlgError("dependent rows")
    y, _ = _lapack().dpotrs(L, rows.rhs[work] - np.einsum("aw,aw->a", vals, u0[cols]), lower=1)
    u = u0 + np.dot(y, Z.T)  # (Z^T is C-ordered: its product costs less)
    place = {k: a for a, k in enumerate(np.asarray(work).tolist())} if balls else {}
    held = [b for b in balls if b.row in place]
    if held and min(float(y[place[b.row]]) for b in held) > 0:
        exact = on_spheres(factor, rows, work, Z, y, held, u)
        if exact is not None:  # the balls' rows are now their tangents there
            u, y = exact
            # their columns: H^-1 E^T times the row's (one sample's) values
            d = len(held[0].offset)
            Z = np.array(Z)
            for b in held:
                Z[:, place[b.row]] = factor.unit_columns(b.index, d) @ rows.vals[b.row, :d]
    if columns is not None:
        columns.append(Z)
    return refine(factor, rows, work, u, y, Z) if refined else (u, y)


def refine(factor: Factor, rows: Rows, work, u, y, Z=None, rounds: int = 3):
    """Iterative refinement of the KKT system ``H u - C^T y = -g``, ``C u = b`` of ``work``.

    The residuals are computed with ``H`` itself (:meth:`Factor.times`),
    each correction with the factorization and the rows' current Schur
    complement; it stops early once both residuals are at the rounding
    error of their own terms (a correction would be rounding), or once a
    correction is below ``factor.settle`` of the step. A factor with its own
    ``refine_kkt(rows, work, u, y, rounds)`` refines instead (one that works on
    part of the unknowns and refines on the whole problem). ``Z``: the rows'
    columns ``H^-1 C_W^T`` when at hand.
    """
    own = getattr(factor, "refine_kkt", None)
    if own is not None:
        return own(rows, work, u, y, rounds)
    cols, vals = rows.cols[work], rows.vals[work]
    Zw = factor.solve_rows(rows, work) if Z is None else Z
    S = np.einsum("aw,awb->ab", vals, Zw[cols])
    flat, rhs, N = cols.ravel(), rows.rhs[work], len(u)
    for done in range(rounds):
        Cty = np.bincount(flat, (vals * y[:, None]).ravel(), N)
        r1 = -factor.grad - factor.times(u) + Cty
        r2 = rhs - np.einsum("aw,aw->a", vals, u[cols])
        if (done or factor.rounding_first) and _at_rounding(factor, cols, vals, u, y, r1, r2,
                                                            rhs):
            break
        du0 = factor.solve(r1)
        dy = solve_small(S, r2 - np.einsum("aw,aw->a", vals, du0[cols]))
        du = du0 + np.dot(dy, Zw.T)
        u = u + du
        y = y + dy
        if float(abs(du).max()) <= factor.settle * float(abs(u).max()):
            break
    return u, y


def _at_rounding(factor: Factor, cols, vals, u, y, r1, r2, rhs) -> bool:
    """Both KKT residuals within twice the rounding error of computing them
    (``eps (|g| + |H| |u| + |C|^T |y|)`` and ``eps (|b| + |C| |u|)``, entrywise)."""
    eps = 2.0 * EPS
    bound = np.bincount(cols.ravel(), (abs(vals) * abs(y)[:, None]).ravel(), len(u))
    bound += abs(factor.grad) + factor.times_abs(abs(u))
    if (abs(r1) > eps * bound).any():
        return False
    size = abs(rhs) + np.einsum("aw,aw->a", abs(vals), abs(u[cols]))
    return bool((abs(r2) <= eps * size).all())


def on_spheres(factor: Factor, rows: Rows, work, Z, y, held, linear=None):
    """The step with the linear rows of ``work`` tight and each ball of ``held`` on its sphere.

    KKT: ``u = u0 + Z y + sum_b H^-1 E_b^T w_b`` (``E_b`` picks the ball's
    sample, ``w_b = -nu_b n_b`` its force) with ``C u = b`` and
    ``p + E_b u - c = -r w_b / |w_b|``: Newton's method on ``(y, w)`` from the
    tangent rows' solution, quadratically convergent (the tangents' own
    fixed point converges only linearly). The balls' rows are moved to the
    tangents at the result. None if Newton does not converge.
    """
    u0 = factor.step
    d = len(held[0].offset)
    ball_rows = {b.row for b in held}
    keys = np.asarray(work).tolist()
    at = {key: a for a, key in enumerate(keys)}
    lin = [a for a, key in enumerate(keys) if key not in ball_rows]
    k = len(lin)
    own = work[lin]
    # G^T (its columns as rows, C-ordered: gathered and multiplied at less cost than G)
    Gt = np.concatenate([Z.T[lin]] + [factor.unit_columns(b.index, d).T for b in held])
    cl, vl = rows.cols[own], rows.vals[own]
    pick = np.array([b.index * d + c for b in held for c in range(d)], np.intp)
    offsets = np.concatenate([b.offset for b in held])
    A = np.concatenate([np.einsum("aw,baw->ab", vl, Gt[:, cl]), Gt[:, pick].T])
    r0 = np.concatenate([np.einsum("aw,aw->a", vl, u0[cl]) - rows.rhs[own], offsets + u0[pick]])
    if linear is None:
        linear = u0 + np.dot(y, Z.T)
    off = offsets + linear[pick]
    z = np.empty(k + d * len(held))
    z[:k] = y[lin]
    for j, b in enumerate(held):
        o = off[j * d: (j + 1) * d]
        z[k + j * d: k + (j + 1) * d] = -y[at[b.row]] * (o / max(math.sqrt(float(o @ o)), 1e-300))
    z = _newton_on_spheres(A, r0, z, k, [b.radius for b in held], d)
    if z is None:
        return None
    y = y.copy()
    y[lin] = z[:k]
    for j, b in enumerate(held):
        w = z[k + j * d: k + (j + 1) * d]
        size = math.sqrt(float(w @ w))
        y[at[b.row]] = size
        b.place(rows, -w / size)
    return u0 + np.dot(z, Gt), y


def _sphere_residual(A, r0, z, k, radii, d):
    """``F(z)`` of :func:`on_spheres`, its balls' blocks ``(at, w, scale, square)``
    (:func:`_sphere_jacobian`) and ``max |F|``; None where a force vanishes.

    The balls' blocks (``d`` numbers each) in Python floats: a handful of
    numbers, for which numpy's per-call cost is most of the work; each block
    added to ``F`` by one slice (the same sums as entry by entry). The Jacobian
    is made only where a Newton step needs it (not at the point that converges).
    """
    F = r0 + A @ z
    values = z.tolist()
    blocks = []
    for j, radius in enumerate(radii):
        at = k + j * d
        w = values[at: at + d]
        size = math.sqrt(math.fsum(x * x for x in w))
        if size == 0:
            return None
        scale = radius / size
        F[at: at + d] += [scale * x for x in w]
        blocks.append((at, w, scale, size * size))
    return F, blocks, float(abs(F).max())


def _sphere_jacobian(A, blocks, d):
    """The Jacobian of :func:`_sphere_residual`'s ``F`` from its balls' ``blocks``."""
    J = A.copy()
    for at, w, scale, square in blocks:
        J[at: at + d, at: at + d] += [[scale * ((a == b) - w[a] * w[b] / square)
                                       for b in range(d)] for a in range(d)]
    return J


def _newton_on_spheres(A, r0, z, k, radii, d):
    """Newton's method with backtracking on ``|F|`` for :func:`on_spheres`; None: failed.

    Converged: ``|F|`` at most 1e-15 of the problem's scale or at the rounding
    error of computing it (``8 eps (|r0| + |A| |z| + radius)``, looked at once
    below 1e-12 of the scale: a further step would only move ``z`` by rounding),
    or no longer falling (rounding) below 1e-10 of it.
    """
    scale = max(float(abs(r0).max()), max(radii))
    found = _sphere_residual(A, r0, z, k, radii, d)
    terms = None
    for _ in range(40):
        if found is None:
            return None
        F, blocks, size = found  # (the size a trial step was accepted by)
        if size <= 1e-15 * scale:
            return z
        if size <= 1e-12 * scale:
            if terms is None:
                terms = abs(r0) + np.repeat(np.concatenate([np.zeros(k), radii]),
                                            [1] * k + [d] * len(radii))
            if size <= 8.0 * EPS * float((terms + abs(A) @ abs(z)).max()):
                return z
        try:
            delta = solve_small(_sphere_jacobian(A, blocks, d), F)
        except np.linalg.LinAlgError:
            return None
        t = 1.0
        for _ in range(30):
            moved = z - t * delta
            trial = _sphere_residual(A, r0, moved, k, radii, d)
            if trial is not None and trial[2] < size:
                break
            if size <= 1e-10 * scale:  # at the rounding floor: Newton has converged
                return z
            t *= 0.5
        else:
            return None
        z, found = moved, trial
    return None


def balls_outside(rows: Rows, u: np.ndarray, balls, work, tol: float) -> bool:
    """Move each ball's row to the tangent at its sample where ``u`` takes that off the ball
    (outside it; or off its sphere when the row is held). Whether a held row moved.

    A row not held keeps its old place as another row (a cut: every tangent
    plane contains the ball), so that the rows only grow and the dual
    active-set method keeps its monotone progress.
    """
    moved = False
    for b in balls:
        d = len(b.offset)
        off = b.offset + u[b.index * d: (b.index + 1) * d]
        length = math.sqrt(float(off @ off))
        held = b.row in work
        slack = tol + 1e-12 * b.radius  # the sphere's own rounding
        if held:
            # Held on its sphere, the sample is then moved along the tangent by the
            # KKT refinement (:func:`refine`) by the sphere solve's own error: off the
            # sphere by its square, a fraction of the slack that the final check allows
            # (and that the caller's polish removes); moving the tangent for that would
            # only repeat the same solve.
            slack = max(slack, 1e-9 * b.radius)
        if length > b.radius + slack or (held and length < b.radius - slack):
            if not held:  # the old tangent stays as a cut: the rows only grow
                b.cuts.append(len(rows.rhs))
                rows.append(b.row)
            b.place(rows, off / length)
            moved = moved or held
    return moved


def raise_row(factor: Factor, rows: Rows, u, work: list, y, p: int, kept=None):
    """Goldfarb and Idnani's step: add row ``p``, violated at the KKT point ``(u, work, y)``.

    Its multiplier rises from 0 along the direction that keeps the working
    rows tight and stationarity exact, until ``p`` is met (it joins the
    working set) or an inequality's multiplier reaches 0 first (it leaves,
    and the rise goes on). The dual objective rises at every step, so no
    working set repeats. Returns ``(u, work, y, changes, kept)``, or None when
    ``p`` cannot be met (the rows are infeasible) or the rise takes
    ``MAX_CHANGES`` changes. ``kept``: the working rows' columns and Schur
    complement ``(idx, Z, vals, cols, S, room, chol)`` when known (the last rise's, its
    rows unchanged since), and so returned for the new working set.
    """
    zp = factor.solve_row(rows, p)
    cp, vp = rows.cols[p], rows.vals[p]
    cpp = float(vp @ zp[cp])
    rhs_p = float(rows.rhs[p])
    raised = 0.0
    if work:  # the working rows' columns and Schur complement, shrunk as rows leave
        room = None  # an array whose first rows are Z's columns, with room for more
        chol = None  # S's Cholesky factor, for working sets over SCHUR_CHOLESKY rows
        if kept is None:
            idx = np.array(work, np.intp)
            Z = factor.solve_rows(rows, idx)
            vals, cols = rows.vals[idx], rows.cols[idx]
            S = np.einsum("aw,awb->ab", vals, Z[cols])
        else:
            idx, Z, vals, cols, S, room, chol = kept
        q = np.einsum("aw,aw->a", vals, zp[cols])  # C_W z_p
        equal = rows.equal[idx].tolist()
    for changes in range(1, MAX_CHANGES + 1):
        z = zp
        j, partial = -1, math.inf
        if work:
            if len(q) > SCHUR_CHOLESKY:
                r, chol = _schur_solve(S, q, chol)
            else:
                r = solve_small(S, q)
            z = zp - np.dot(r, Z.T)  # (Z^T is C-ordered: its product costs less)
            # the ratio test over the few working rows in Python numbers (numpy's calls
            # cost more than the arithmetic): the first smallest ratio, as argmin takes it
            for a, (ya, ra) in enumerate(zip(y.tolist(), r.tolist(), strict=True)):
                if ra > 0 and not equal[a] and ya / ra < partial:
                    j, partial = a, ya / ra
        cz = float(vp @ z[cp])
        full = (rhs_p - float(vp @ u[cp])) / cz if cz > 1e-12 * cpp else math.inf
        t = min(full, partial)
        if not math.isfinite(t):
            return None
        if math.isfinite(full):
            u = u + t * z
        if work:
            y = y - t * r
        raised += t
        if full <= partial:
            return u, work + [p], np.concatenate([y, [raised]]), changes, _bordered(
                (idx, Z, vals, cols, S, q, room, chol) if work else None, p, zp, cp, vp,
                cpp)
        del work[j]
        del equal[j]
        keep = [a for a in range(len(idx)) if a != j]  # (np.delete's wrapper costs more)
        y = y[keep]
        k = len(idx)
        if room is None:
            room = _room(Z.T[keep], k - 1)
        else:  # the later columns move up one row of the room (no new array)
            room[j:k - 1] = room[j + 1:k]
        idx, Z, vals, cols, q = idx[keep], room[:k - 1].T, vals[keep], cols[keep], q[keep]
        S = S[keep][:, keep]
        chol = None  # (factored again when needed)
    return None


def _room(columns: np.ndarray, k: int) -> np.ndarray:
    """A room for working rows' columns (their columns as its first ``k`` rows, ``columns``
    (k, N)), with space for more: a row that joins is copied in, none is moved."""
    room = np.empty((max(2 * (k + 1), 8), columns.shape[1]))
    room[:k] = columns
    return room


def _bordered(known, p: int, zp, cp, vp, cpp: float):
    """The columns, Schur complement and its Cholesky factor ``(idx, Z, vals, cols, S,
    room, L)`` of the working rows ``known = (idx, Z, vals, cols, S, C_W z_p, room, L)``
    (None: none) with row ``p`` added. ``room``: None, or the array (:func:`_room`) whose
    first rows are ``Z``'s columns (``Z`` is a view of it), with room for more (a row that
    joins then copies only its own column: ``Z`` grows in place). ``L``: None, or ``S``'s
    lower Cholesky factor, then bordered by the new row (None where the new pivot is not
    clearly positive: factored again when needed)."""
    if known is None:
        room = _room(zp[None], 1)
        return (np.array([p], np.intp), room[:1].T, vp[None], cp[None],
                np.array([[cpp]]), room, None)
    idx, Z, vals, cols, S, q, room, L = known
    k = len(idx)
    bordered = np.empty((k + 1, k + 1))
    bordered[:k, :k] = S
    bordered[:k, k] = q
    bordered[k, :k] = vp @ Z[cp]
    bordered[k, k] = cpp
    if room is None or len(room) <= k:
        room = _room(Z.T, k)
    room[k] = zp
    if L is not None:  # S' = [[S, q], [q^T, c]]: L' = [[L, 0], [w^T, sqrt(c - w.w)]]
        w, info = _lapack().dtrtrs(L, bordered[k, :k][:, None], lower=1)
        pivot = cpp - float(w[:, 0] @ w[:, 0]) if info == 0 else -1.0
        if pivot > 1e3 * k * EPS * cpp:
            grown = np.zeros((k + 1, k + 1))
            grown[:k, :k] = L
            grown[k, :k] = w[:, 0]
            grown[k, k] = math.sqrt(pivot)
            L = grown
        else:
            L = None
    return (np.concatenate([idx, [p]]), room[:k + 1].T, np.concatenate([vals, vp[None]]),
            np.concatenate([cols, cp[None]]), bordered, room, L)


def solve(factor: Factor, rows: Rows, tol: float, start=(), balls=()):
    """The exact minimiser of the model over the rows; ``(u, working set)`` or None.

    Goldfarb and Idnani's dual active-set method (:func:`raise_row`) from
    the unconstrained step: the most violated row is added, one at a time,
    until every row is met to ``tol``; equality rows join first and never
    leave. It ends at the QP's KKT point (the working rows tight, every
    inequality's multiplier non-negative), or gives up (None: the caller's
    interior-point method takes over) on infeasible rows or after
    ``MAX_CHANGES`` changes. ``balls`` (:class:`BallRow`): rows that stand
    for tolerance balls, held on their spheres when in the working set
    (:func:`on_spheres`, the row moved to the tangent there) and moved to
    the tangent at the step's sample when it leaves the ball; the method
    then goes on from the new rows. ``start``: a warm start, rows expected
    in the working set (the last solve's); the method then begins at the
    exact solution with those rows and the equality rows held, less the
    inequalities whose multipliers are negative there
    (:func:`held_exactly`): a dual-feasible point, from which Goldfarb and
    Idnani's method reaches the same optimum, usually in far fewer changes.
    Dependent rows there: a cold start.
    """
    found = kkt(factor, rows, tol, start, balls)
    return None if found is None else found[:2]


def kkt(factor: Factor, rows: Rows, tol: float, start=(), balls=()):
    """:func:`solve` with the multipliers: ``(u, working set, y)`` or None.

    ``H u + g = sum_{k in work} y_k c_k``, ``y_k >= 0`` for the inequality
    rows (to rounding).
    """
    pending = np.flatnonzero(rows.equal).tolist()
    for k in pending:  # oriented so that each is added as violated
        if float(rows.vals[k] @ factor.step[rows.cols[k]]) > rows.rhs[k]:
            rows.vals[k], rows.rhs[k] = -rows.vals[k], -rows.rhs[k]
    work: list[int] = []
    u, y = factor.step.copy(), np.zeros(0)
    changes = rounds = 0
    # Each violated row joins about once; MAX_CHANGES more for the rest.
    values = rows.values(u)
    violated = values < rows.rhs - tol
    limit = MAX_CHANGES + 4 * int(np.count_nonzero(violated))
    if not len(start) and violated.any():
        # the rows likely to join first, prepared at once (from the violated ones, the
        # most violated first)
        slack = values - rows.rhs
        factor.prefetch(rows, np.argsort(slack, kind="stable")[: int(violated.sum())])
    # A cold start leaves a held ball's row where it is until the working set's exact
    # solution (held_exactly) moves it: moved at every step, as a warm start moves it, the
    # row leaves the working rows' step stale, and the rise drops the row and adds it
    # again (the constraints benchmark's convex solve: 9 rises and one exact solve
    # instead of 11 and 3; the same optimum).
    cold = not len(start)
    if len(start):
        warm = sorted({int(k) for k in start if 0 <= k < len(rows.rhs)}
                      | {int(k) for k in pending})
    kept = None  # the working rows' columns and Schur complement (raise_row)
    if len(start):
        found = held_exactly(factor, rows, warm, balls, tol)
        if found is not None and found[0] is not None:
            return found[0], warm, found[2]
        if found is not None:
            work, u, y, pending, rounds = warm, found[1], found[2], [], 1
            kept = found[3]
    while changes <= limit and rounds <= BALL_ROUNDS:
        if pending:
            p = int(pending.pop(0))
        else:
            if balls_outside(rows, u, [b for b in balls if b.row not in work] if cold
                             else balls, work, tol):
                kept = None  # a working row moved
            slack = rows.values(u) - rows.rhs
            slack[work] = np.inf
            p = int(slack.argmin()) if len(slack) else -1
            if p < 0 or slack[p] >= -tol:
                found = held_exactly(factor, rows, work, balls, tol, kept)
                if found is None:
                    return None
                if found[0] is not None:
                    return found[0], work, found[2]
                u, y = found[1], found[2]
                rounds += 1
                kept = found[3]  # (None: a held ball's row moved)
                continue
        step = raise_row(factor, rows, u, list(work), y, p, kept)
        if step is None:
            return None
        u, work, y, made, kept = step
        changes += made
    return None


def _far_outside(rows: Rows, work, u, far: float = FAR) -> bool:
    """Whether ``u`` violates a row outside ``work`` by far more than a refinement moves it.

    The refinement's corrections are at the rounding level of the factor
    (``far`` of the row's own terms at most): such a point is not the
    optimum either way, and the method goes on from it unrefined (its
    last solve is refined).
    """
    values = rows.values(u)
    miss = rows.rhs - values
    miss[work] = -np.inf
    k = int(miss.argmax())
    size = abs(float(rows.rhs[k])) + float(abs(rows.vals[k]) @ abs(u[rows.cols[k]]))
    return bool(miss[k] > far * size)


def held_exactly(factor: Factor, rows: Rows, work: list, balls, tol: float, kept=None):
    """The working set's exact solution, balls on their spheres.

    Returns ``(u, None, y)`` if it is the QP's optimum; ``(None, u, y)``
    if the method goes on from there (the balls' rows moved, or rows left
    whose multipliers turned negative once the balls sat on their spheres:
    ``work`` shrinks in place); None if the rows are dependent. A ball's
    cuts leave the working set while the ball's own row is in it: on its
    sphere the sample meets every tangent, and a cut held with the sphere
    makes the conditions singular (the cut's multiplier is 0 there). ``kept``:
    :func:`raise_row`'s columns and Schur complement of the working rows, when known
    (used while the working set is theirs).
    """
    cuts = {c for b in balls if b.row in work for c in b.cuts}
    if cuts:
        work[:] = [k for k in work if k not in cuts]
    known = None
    if kept is not None and kept[0].tolist() == work:
        known = kept[1], kept[4]
    Z = None  # the rows' columns at the last solve (its balls' rows moved)
    while True:
        idx = np.array(work, np.intp)
        rough = factor.rough_signs and len(idx) > 0
        columns: list = []
        try:
            u, y = equality_solve(factor, rows, idx, balls, refined=not rough, known=known,
                                  columns=columns)
            Z = columns[0] if columns else None
            signed = np.where(rows.equal[idx], np.inf, y) if len(idx) else y
            drop = -1
            if rough and signed.min() < -ROUGH * max(float(np.abs(y).max()), 1e-300):
                # clearly negative before refinement: it leaves, no refinement needed
                drop = int(signed.argmin())
            else:
                if rough and not _far_outside(rows, idx, u, factor.far):
                    u, y = refine(factor, rows, idx, u, y, Z)
                    signed = np.where(rows.equal[idx], np.inf, y)
                if not len(idx) or signed.min() >= -1e-9 * max(float(np.abs(y).max()),
                                                                1e-300):
                    break
                drop = int(signed.argmin())
            del work[drop]
            # the other rows' columns stay (the balls' rows as the last solve left them)
            known = _without(Z, rows, work, drop) if Z is not None else None
        except np.linalg.LinAlgError:
            return None
    moved = balls_outside(rows, u, balls, work, tol)
    slack = rows.values(u) - rows.rhs
    slack[idx] = np.inf
    if not moved and (not len(slack) or slack.min() >= -tol):
        return u, None, y, None
    # the working rows' columns and Schur complement for the rises that go on (none when a
    # held ball's row moved)
    going = None
    if not moved and Z is not None and len(idx):
        vals, cols = rows.vals[idx], rows.cols[idx]
        going = (idx, Z, vals, cols, np.einsum("aw,awb->ab", vals, Z[cols]), None, None)
    return (None, u, np.where(rows.equal[idx], y, np.maximum(y, 0.0)) if len(y) else y,
            going)


def _without(Z: np.ndarray, rows: Rows, work: list, drop: int):
    """``(Z, S)`` of the rows ``work`` from the columns ``Z`` of the rows before row
    position ``drop`` left: the column dropped, ``S = C_W Z`` formed as
    :func:`equality_solve` forms it."""
    keep = [a for a in range(Z.shape[1]) if a != drop]
    Zw = Z.T[keep].T  # (its columns as C-ordered rows, as the solves give them)
    idx = np.array(work, np.intp)
    return Zw, np.einsum("aw,awb->ab", rows.vals[idx], Zw[rows.cols[idx]])
