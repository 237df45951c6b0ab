"""Relaxed ARAP (eq 21) under tolerance balls, regions, bounds, directions and obstacles.

The exact solver's Levenberg-Marquardt descent (:mod:`.lm`) with every
step taken inside the constraints. Each iteration minimises the damped
Gauss-Newton model of eq 21 at the current iterate ``x``,
``||J u + r||^2 + lambda u^T D u`` (``J`` the banded Jacobian of the
residuals, with the cone rows of eq 17 in d >= 3), over the steps ``u``
that keep every constraint:

- first without the inequality constraints, one banded Cholesky solve as in
  :mod:`.lm`: when ``x + u`` already meets every constraint (exactly,
  obstacles checked geometrically) it is also the constrained model's
  minimiser (to the obstacles' linearisation);
- otherwise as the exact solution of the convex QP over the constraints'
  rows (:func:`_active_set`): Goldfarb and Idnani's dual active-set
  method from that unconstrained step, on the same banded factorisation
  (each row costs one banded solve, the working set stays a few rows), the
  KKT solves refined with the damped matrix itself. Regions, bounds and
  directions are exact rows, held samples eliminated, a tolerance ball a
  tangent row held on its sphere by Newton's method once it is in the
  working set, and every obstacle is linearised into half-spaces at ``x``,
  per sample and per segment near it
  (:func:`laptraj.solvers.obstacles.linearise`; segment distances only for
  segments that may be near), again at every iteration. When the step is
  not clear of an obstacle (the linearisation's second-order error), the
  obstacles are linearised again at that step, those half-spaces added to
  the earlier ones (each bounds another point of a segment, so together
  they cover a segment that slides along an obstacle), and the QP solved
  again, at most ``RELINEARISE`` times. Should the active set give up
  (degenerate rows), the QP goes to :func:`laptraj.solvers.qp.solve` with
  a :class:`~laptraj.solvers.qp.LeastSquares` objective instead; at tiny
  damping, where the damped matrix is nearly singular along the
  similarity motions eq 21 does not see, the step is rejected and the
  damping grows instead.

A step is accepted only if the true cost of eq 21 falls and the result
meets every constraint (:func:`laptraj.constraints.check.worst`, a tenth
of the slack the final check allows), so the result is never worse than
the start and always feasible. The damping follows :mod:`.lm` (Nielsen's
update, Moré's scaling), and so do the convergence tests: the cost at its
rounding floor, an accepted step lowering it by at most ``tolerance``
(relative; for a step of the interior-point fallback at least
``QP_TOLERANCE``, that method's noise), a stall, or no step lowering the cost beyond rounding. At
a converged point the QP's step is zero, so its optimality conditions are
the KKT conditions of eq 21 under the (linearised) constraints: a first-
order point, checked in the tests by a finite-difference probe along
feasible directions.

When the constraints are inactive at the unconstrained optimum, that
optimum is the answer: :func:`arap_constrained` first runs the
unconstrained exact solver and keeps its result if it meets every
constraint.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from laptraj.constraints.check import worst
from laptraj.solvers.arap.geometry import _columns
from laptraj.solvers.arap.linearization import _linearize
from laptraj.solvers.arap.lm import (
    _CONE_DECAY,
    _CONE_INITIAL,
    _accepted_stop,
    _cone,
    _cone_blocks,
    _cone_curvature,
    _cost_noise,
    _cost_parts,
    _rounding,
    _start,
    _stopped,
)
from laptraj.solvers.arap.normal import _MAX_DAMPING, _NormalEquations
from laptraj.solvers.arap.objective import _reference_terms, _Report

#: Relative cost decrease that counts as converged for a QP step (the
#: interior-point method's steps carry noise of about 1e-10 of their scale).
QP_TOLERANCE = 1e-9

#: Re-linearisations of the obstacles at a step that is not clear.
RELINEARISE = 3

#: Damping (relative to Moré's scaling) below which an active-set solve that
#: gives up is taken as a rejected step rather than handed to Clarabel: there
#: the damped matrix's condition (similarity motions are free in eq 21) and
#: not the rows is what stops it.
ILL_CONDITIONED = 1e-12

#: Fraction of the final check's slack that an accepted iterate may use.
ACCEPT_SLACK = 0.1

#: Kinds solved here (``closed`` is not).
KINDS = frozenset({"ball", "region", "direction", "bounds", "obstacle"})


@dataclasses.dataclass
class _ConstrainedReport(_Report):
    """A constrained descent: :class:`_Report` plus the QP solves it made."""

    qp_solves: int = 0
    clarabel_solves: int = 0
    constrained_steps: int = 0


def meets(system, points: np.ndarray, fraction: float = ACCEPT_SLACK) -> bool:
    """Every constraint of ``system`` met, within ``fraction`` of the final check's slack."""
    return all(v.amount <= fraction * v.slack for v in worst(system, points).values())


def _jacobian(lin, cone=None, curvature=None):
    """The residual rows of the damped model as a sparse (R, n d) matrix (sample-major).

    Rows: the two residuals of every term (angle, ratio); with ``cone``
    (d >= 3) ``d`` more rows per term, ``sqrt(K w) plane (b/|b| - cos a/|a|)``,
    whose squares are the cone curvature blocks of :func:`.lm._cone_blocks`.
    """
    import scipy.sparse as sp

    x, y = lin.x[:2], lin.y[:2]  # (2, d, m)
    _, d, m = x.shape
    n = m + 2
    t = np.arange(m)
    # gradient of row (R, t) on samples t, t+1, t+2: -x, x - y, y
    grads = np.stack((-x, x - y, y), axis=2)  # (2, d, 3, m)
    rows = np.broadcast_to((2 * t)[None, None, None, :] + np.arange(2)[:, None, None, None],
                           grads.shape)
    cols = np.broadcast_to((t[None, :] + np.arange(3)[:, None])[None, None] * d
                           + np.arange(d)[None, :, None, None], grads.shape)
    parts_r, parts_c, parts_v = [rows.ravel()], [cols.ravel()], [grads.ravel()]
    total = 2 * m
    if cone is not None:
        k = np.sqrt(np.maximum(curvature * cone.weight, 0.0))
        coef = np.stack((cone.cos / cone.la, -cone.cos / cone.la - 1.0 / cone.lb,
                         1.0 / cone.lb))  # (3, m) on samples t, t+1, t+2
        # row (c1, t) = k_t plane[c1, c2, t] * coef[j, t] on column (t + j) d + c2
        vals = k[None, None, None, :] * cone.plane[:, :, None, :] * coef[None, None, :, :]
        r = np.broadcast_to(total + t[None, None, None, :] * d
                            + np.arange(d)[:, None, None, None], vals.shape)
        c = np.broadcast_to((t[None, :] + np.arange(3)[:, None])[None, None] * d
                            + np.arange(d)[None, :, None, None], vals.shape)
        parts_r.append(r.ravel())
        parts_c.append(c.ravel())
        parts_v.append(vals.ravel())
        total += m * d
    J = sp.csr_matrix((np.concatenate(parts_v),
                       (np.concatenate(parts_r), np.concatenate(parts_c))),
                      shape=(total, n * d))
    r = np.zeros(total)
    r[: 2 * m] = lin.r.T.ravel()
    return J, r


#: Changes of the working set an active-set solve may make, beyond four per
#: row the unconstrained step violates, before it gives the step up.
MAX_CHANGES = 60

#: Rounds of moving the balls' rows to their tangents an active-set solve
#: may make.
BALL_ROUNDS = 6

@dataclasses.dataclass
class _Rows:
    """Linear rows ``vals . u[cols] >= rhs`` (``= rhs`` where ``equal``) in the step ``u``.

    ``u`` is the step (n d,), sample-major; every row touches at most two
    samples (``cols``, ``vals``: (m, 2 d); unused entries have value 0).
    """

    cols: np.ndarray
    vals: np.ndarray
    rhs: np.ndarray
    equal: np.ndarray

    @classmethod
    def empty(cls, d: int) -> _Rows:
        return cls(np.zeros((0, 2 * d), np.intp), np.zeros((0, 2 * d)), np.zeros(0),
                   np.zeros(0, dtype=bool))

    def join(self, *others: _Rows) -> _Rows:
        parts = (self, *others)
        return _Rows(*(np.concatenate([getattr(p, f) for p in parts])
                       for f in ("cols", "vals", "rhs", "equal")))

    def unique(self) -> _Rows:
        """The rows without repeats (the same row once, with its largest right-hand side).

        A segment's row with its nearest point at an end is that end's row.
        """
        if not len(self.rhs):
            return self
        zero = self.vals == 0
        order = np.argsort(np.where(zero, np.iinfo(np.intp).max, self.cols), axis=1,
                           kind="stable")
        cols = np.take_along_axis(np.where(zero, 0, self.cols), order, axis=1)
        vals = np.take_along_axis(self.vals, order, axis=1)
        key = np.concatenate([cols.astype(float), vals, self.equal[:, None]], axis=1)
        _, first, group = np.unique(key, axis=0, return_index=True, return_inverse=True)
        rhs = np.full(len(first), -np.inf)
        np.maximum.at(rhs, group.ravel(), self.rhs)
        return _Rows(cols[first], vals[first], rhs, self.equal[first])

    def append(self, k: int) -> None:
        """Append a copy of row ``k`` (in place)."""
        self.cols = np.concatenate([self.cols, self.cols[k: k + 1]])
        self.vals = np.concatenate([self.vals, self.vals[k: k + 1]])
        self.rhs = np.concatenate([self.rhs, self.rhs[k: k + 1]])
        self.equal = np.concatenate([self.equal, self.equal[k: k + 1]])

    def values(self, u: np.ndarray) -> np.ndarray:
        """``vals . u[cols]`` of every row."""
        return np.einsum("mw,mw->m", self.vals, u[self.cols])


def _pair_rows(i, j, a, b, rhs, d, held, equal=False) -> _Rows:
    """Rows ``a[k] . u_{i[k]} + b[k] . u_{j[k]} >= rhs[k]``; held unknowns dropped (u = 0)."""
    i, j = np.asarray(i, np.intp), np.asarray(j, np.intp)
    c = np.arange(d)
    cols = np.concatenate([i[:, None] * d + c, j[:, None] * d + c], axis=1)
    vals = np.concatenate([np.asarray(a, float), np.asarray(b, float)], axis=1)
    vals = np.where(held[cols], 0.0, vals)
    return _Rows(cols, vals, np.asarray(rhs, float), np.full(len(rhs), equal))


def _halfspace_rows(hs, points, held) -> _Rows:
    """The half-spaces ``n . ((1 - t) p_i + t p_j) >= h`` as rows in the step from ``points``."""
    d = points.shape[1]
    other = hs.index if hs.other is None else hs.other
    t = np.zeros(len(hs.index)) if hs.t is None else hs.t
    rhs = hs.offsets - np.einsum("ij,ij->i", hs.normals, hs.points(points))
    return _pair_rows(hs.index, other, (1 - t)[:, None] * hs.normals, t[:, None] * hs.normals,
                      rhs, d, held)


def _convex_rows(system, points, held) -> _Rows:
    """Regions, bounds and directions as rows in the step from ``points`` (exact: linear)."""
    n, d = points.shape
    parts = [_Rows.empty(d)]
    boxes = [(np.array([r.index]), r.lo, r.hi) for r in system.regions]
    if system.bounds is not None:
        boxes.append((np.arange(n), system.bounds.lo, system.bounds.hi))
    eye = np.eye(d)
    for idx, lo, hi in boxes:
        i = np.repeat(idx, d)
        e = np.tile(eye, (len(idx), 1))
        p = points[idx].ravel()
        zero = np.zeros_like(e)
        parts.append(_pair_rows(i, i, e, zero, np.tile(lo, len(idx)) - p, d, held))
        parts.append(_pair_rows(i, i, -e, zero, p - np.tile(hi, len(idx)), d, held))
    for dr in system.directions:
        i, j = dr.index, (dr.index + 1) % n
        w = points[j] - points[i]
        basis = _complement_of(dr.unit)  # (d, d - 1)
        a = np.vstack([basis.T, dr.unit[None]])
        ones = np.ones(d, np.intp)
        rows = _pair_rows(i * ones, j * ones, -a, a, -(a @ w), d, held)
        rows.equal[: d - 1] = True
        parts.append(rows)
    out = parts[0].join(*parts[1:])
    keep = np.any(out.vals != 0, axis=1)  # a row on held samples only is met as it stands
    return _Rows(out.cols[keep], out.vals[keep], out.rhs[keep], out.equal[keep])


def _step_rows(system, points, held, halfspaces=None):
    """Every constraint's rows in the step from ``points`` and the balls' rows ``(rows, balls)``.

    Regions, bounds and directions exactly (:func:`_convex_rows`), each
    tolerance ball on a free sample by its tangent at ``points``
    (:class:`_BallRow`), and the obstacles' ``halfspaces``, without repeats.
    """
    d = points.shape[1]
    rows = _convex_rows(system, points, held)
    balls = []
    for ball in system.balls:
        if held[ball.index * d]:
            continue
        off = points[ball.index] - ball.center
        length = float(np.linalg.norm(off))
        balls.append(_BallRow(len(rows.rhs), ball.index, off, ball.radius))
        rows = rows.join(_pair_rows([ball.index], [ball.index], np.zeros((1, d)),
                                    np.zeros((1, d)), [0.0], d, held))
        balls[-1].place(rows, off / length if length > 0 else np.eye(d)[0])
    if halfspaces is not None:
        rows = rows.join(_halfspace_rows(halfspaces, points, held).unique())
    return rows, balls


def _complement_of(u: np.ndarray) -> np.ndarray:
    """An orthonormal basis ``(d, d - 1)`` of the directions perpendicular to ``u``."""
    d = len(u)
    q, _ = np.linalg.qr(np.column_stack([u, np.eye(d)]))
    return q[:, 1:d]


class _Factor:
    """The damped model ``H = A + lambda D`` (band ``band`` of bandwidth ``width``, the
    damping ``shift``, gradient ``grad``), its banded Cholesky factor and the
    unconstrained ``step``; solves with ``H`` cached by row."""

    def __init__(self, factor: np.ndarray, step: np.ndarray, band, width: int, shift, grad):
        self.factor, self.step = factor, step
        self.band, self.width, self.shift, self.grad = band, width, shift, grad
        self.columns: dict[bytes, np.ndarray] = {}

    def times(self, u: np.ndarray) -> np.ndarray:
        """``H u`` (exact to rounding: the band itself, not the factor)."""
        from scipy.linalg import blas

        return blas.dsbmv(self.width, 1.0, self.band, u) + self.shift * u

    def solve(self, v: np.ndarray) -> np.ndarray:
        """``H^-1 v``."""
        from scipy.linalg import lapack

        z, info = lapack.dpbtrs(self.factor, v[:, None])
        if info != 0:
            raise np.linalg.LinAlgError("dpbtrs failed")
        return z[:, 0]

    def unit_columns(self, index: int, d: int) -> np.ndarray:
        """``H^-1 E^T`` (n d, d), ``E`` the coordinates of sample ``index``."""
        from scipy.linalg import lapack

        key = b"unit" + index.to_bytes(8, "little")
        if key not in self.columns:
            rhs = np.zeros((len(self.step), d), order="F")
            rhs[index * d + np.arange(d), np.arange(d)] = 1.0
            z, info = lapack.dpbtrs(self.factor, rhs)
            if info != 0:
                raise np.linalg.LinAlgError("dpbtrs failed")
            self.columns[key] = z
        return self.columns[key]

    def solve_rows(self, rows: _Rows, which: np.ndarray) -> np.ndarray:
        """``H^-1 c_k`` (n d, len(which)) for the rows ``which``."""
        from scipy.linalg import lapack

        keys = [rows.cols[k].tobytes() + rows.vals[k].tobytes() for k in which]
        missing = [a for a, key in enumerate(keys) if key not in self.columns]
        if missing:
            rhs = np.zeros((len(self.step), len(missing)), order="F")
            for col, a in enumerate(missing):
                np.add.at(rhs[:, col], rows.cols[which[a]], rows.vals[which[a]])
            z, info = lapack.dpbtrs(self.factor, rhs)
            if info != 0:
                raise np.linalg.LinAlgError("dpbtrs failed")
            for col, a in enumerate(missing):
                self.columns[keys[a]] = z[:, col]
        return np.column_stack([self.columns[key] for key in keys]) if keys else \
            np.zeros((len(self.step), 0))


@dataclasses.dataclass(frozen=True)
class _BallRow:
    """A tolerance ball in the active set: its tangent row ``row`` (moved along), the
    sample ``index``, ``offset = p_i - c`` at the iterate and the ``radius``."""

    row: int
    index: int
    offset: np.ndarray
    radius: float

    def place(self, rows: _Rows, normal: np.ndarray) -> None:
        """Make the row the tangent plane at the ball's point along ``normal`` (unit)."""
        d = len(normal)
        rows.vals[self.row, :d] = -normal
        rows.vals[self.row, d:] = 0.0
        rows.rhs[self.row] = float(normal @ self.offset) - self.radius


def _equality_solve(factor: _Factor, rows: _Rows, work: np.ndarray, balls=()):
    """The model's minimiser with the rows ``work`` held as equalities; ``(u, y)``.

    ``u = u0 + Z y`` with ``Z = H^-1 C_W^T`` and ``(C_W Z) y = b_W - C_W u0``
    (``u0`` the unconstrained step): the KKT conditions ``H u + g = C_W^T y``.
    A ball whose tangent row is held is then held on its sphere exactly
    (:func:`_on_spheres`). At small damping ``H`` is nearly singular along
    the similarity motions that eq 21 does not see, so ``u0`` and ``Z y``
    cancel: the KKT residuals, computed with ``H`` itself, are corrected by
    iterative refinement. Raises LinAlgError when the rows are (numerically)
    dependent.
    """
    u0 = factor.step
    if not len(work):
        return u0, np.zeros(0)
    Z = factor.solve_rows(rows, work)
    cols, vals = rows.cols[work], rows.vals[work]
    S = np.einsum("aw,awb->ab", vals, Z[cols])
    S = 0.5 * (S + S.T)
    L = np.linalg.cholesky(S)
    if np.min(np.diag(L)) ** 2 <= 1e-13 * np.max(np.diag(S)):
        raise np.linalg.LinAlgError("dependent rows")

    def schur(v):
        return np.linalg.solve(L.T, np.linalg.solve(L, v))

    y = schur(rows.rhs[work] - np.einsum("aw,aw->a", vals, u0[cols]))
    u = u0 + Z @ y
    place = {int(k): a for a, k in enumerate(work)}
    held = [b for b in balls if b.row in place]
    if held and min(y[place[b.row]] for b in held) > 0:
        exact = _on_spheres(factor, rows, work, Z, y, held)
        if exact is not None:  # the balls' rows are now their tangents there
            u, y = exact
    return _refine(factor, rows, work, u, y)


def _refine(factor: _Factor, rows: _Rows, work, u, y, rounds: int = 3):
    """Iterative refinement of the KKT system ``H u - C^T y = -g``, ``C u = b`` of ``work``.

    The residuals are computed with ``H`` itself (:meth:`_Factor.times`),
    each correction with the factorization and the rows' current Schur
    complement.
    """
    cols, vals = rows.cols[work], rows.vals[work]
    Zw = factor.solve_rows(rows, work)
    S = np.einsum("aw,awb->ab", vals, Zw[cols])
    for _ in range(rounds):
        Cty = np.zeros_like(u)
        np.add.at(Cty, cols.ravel(), (vals * y[:, None]).ravel())
        r1 = -factor.grad - factor.times(u) + Cty
        r2 = rows.rhs[work] - np.einsum("aw,aw->a", vals, u[cols])
        du0 = factor.solve(r1)
        dy = np.linalg.solve(S, r2 - np.einsum("aw,aw->a", vals, du0[cols]))
        u = u + du0 + Zw @ dy
        y = y + dy
    return u, y


def _on_spheres(factor: _Factor, rows: _Rows, work, Z, y, held):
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
    at = {int(k): a for a, k in enumerate(work)}
    lin = [a for a, k in enumerate(work) if all(b.row != k for b in held)]
    G = np.column_stack([Z[:, lin]] + [factor.unit_columns(b.index, d) for b in held])
    cl, vl = rows.cols[work[lin]], rows.vals[work[lin]]
    picks = [slice(b.index * d, (b.index + 1) * d) for b in held]
    A = np.vstack([np.einsum("aw,awb->ab", vl, G[cl])] + [G[s] for s in picks])
    r0 = np.concatenate([np.einsum("aw,aw->a", vl, u0[cl]) - rows.rhs[work[lin]]]
                        + [b.offset + u0[s] for b, s in zip(held, picks, strict=True)])
    linear = u0 + Z @ y
    normals = []
    for b, s in zip(held, picks, strict=True):
        off = b.offset + linear[s]
        normals.append(off / max(float(np.linalg.norm(off)), 1e-300))
    z = np.concatenate([y[lin]] + [-y[at[b.row]] * v for b, v in zip(held, normals,
                                                                       strict=True)])
    z = _newton_on_spheres(A, r0, z, len(lin), [b.radius for b in held], d)
    if z is None:
        return None
    k = len(lin)
    y = y.copy()
    y[lin] = z[:k]
    for j, b in enumerate(held):
        w = z[k + j * d: k + (j + 1) * d]
        y[at[b.row]] = float(np.linalg.norm(w))
        b.place(rows, -w / np.linalg.norm(w))
    return u0 + G @ z, y


def _sphere_residual(A, r0, z, k, radii, d):
    """``F(z)`` of :func:`_on_spheres` and its Jacobian; None where a force vanishes."""
    F = r0 + A @ z
    J = A.copy()
    for j, radius in enumerate(radii):
        s = slice(k + j * d, k + (j + 1) * d)
        w = z[s]
        size = float(np.linalg.norm(w))
        if size == 0:
            return None
        F[s] += radius * w / size
        J[s, s] += (radius / size) * (np.eye(d) - np.outer(w, w) / size**2)
    return F, J


def _newton_on_spheres(A, r0, z, k, radii, d):
    """Newton's method with backtracking on ``|F|`` for :func:`_on_spheres`; None: failed.

    Converged: ``|F|`` at most 1e-15 of the problem's scale, or no longer
    falling (rounding) below 1e-10 of it.
    """
    scale = max(float(np.abs(r0).max()), max(radii))
    found = _sphere_residual(A, r0, z, k, radii, d)
    for _ in range(40):
        if found is None:
            return None
        F, J = found
        size = float(np.abs(F).max())
        if size <= 1e-15 * scale:
            return z
        try:
            delta = np.linalg.solve(J, F)
        except np.linalg.LinAlgError:
            return None
        t = 1.0
        for _ in range(30):
            trial = _sphere_residual(A, r0, z - t * delta, k, radii, d)
            if trial is not None and float(np.abs(trial[0]).max()) < size:
                break
            if size <= 1e-10 * scale:  # at the rounding floor: Newton has converged
                return z
            t *= 0.5
        else:
            return None
        z, found = z - t * delta, trial
    return None


def _balls_outside(rows: _Rows, u: np.ndarray, balls, work, tol: float) -> bool:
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
        length = float(np.linalg.norm(off))
        held = b.row in work
        slack = tol + 1e-12 * b.radius  # the sphere's own rounding
        if length > b.radius + slack or (held and length < b.radius - slack):
            if not held:  # the old tangent stays as a cut: the rows only grow
                rows.append(b.row)
            b.place(rows, off / length)
            moved = moved or held
    return moved


def _raise_row(factor: _Factor, rows: _Rows, u, work: list, y, p: int):
    """Goldfarb and Idnani's step: add row ``p``, violated at the KKT point ``(u, work, y)``.

    Its multiplier rises from 0 along the direction that keeps the working
    rows tight and stationarity exact, until ``p`` is met (it joins the
    working set) or an inequality's multiplier reaches 0 first (it leaves,
    and the rise goes on). The dual objective rises at every step, so no
    working set repeats. Returns ``(u, work, y, changes)``, or None when
    ``p`` cannot be met (the rows are infeasible) or the rise takes
    ``MAX_CHANGES`` changes.
    """
    zp = factor.solve_rows(rows, np.array([p]))[:, 0]
    cp, vp = rows.cols[p], rows.vals[p]
    cpp = float(vp @ zp[cp])
    raised = 0.0
    for changes in range(1, MAX_CHANGES + 1):
        idx = np.array(work, np.intp)
        r = np.zeros(0)
        z = zp
        if len(idx):
            Z = factor.solve_rows(rows, idx)
            S = np.einsum("aw,awb->ab", rows.vals[idx], Z[rows.cols[idx]])
            r = np.linalg.solve(S, np.einsum("aw,aw->a", rows.vals[idx], zp[rows.cols[idx]]))
            z = zp - Z @ r
        cz = float(vp @ z[cp])
        full = (rows.rhs[p] - float(vp @ u[cp])) / cz if cz > 1e-12 * cpp else np.inf
        blocking = ~rows.equal[idx] & (r > 0)
        ratios = np.where(blocking, y / np.where(blocking, r, 1.0), np.inf)
        j = int(np.argmin(ratios)) if len(idx) else -1
        partial = float(ratios[j]) if len(idx) else np.inf
        t = min(full, partial)
        if not np.isfinite(t):
            return None
        if np.isfinite(full):
            u = u + t * z
        y = y - t * r
        raised += t
        if full <= partial:
            return u, work + [p], np.append(y, raised), changes
        del work[j]
        y = np.delete(y, j)
    return None


def _active_set(factor: _Factor, rows: _Rows, tol: float, start=(), balls=()):
    """The exact minimiser of the damped model over the rows; ``(u, working set)`` or None.

    Goldfarb and Idnani's dual active-set method (:func:`_raise_row`) from
    the unconstrained step: the most violated row is added, one at a time,
    until every row is met to ``tol``; equality rows join first and never
    leave. It ends at the QP's KKT point (the working rows tight, every
    inequality's multiplier non-negative), or gives up (None: Clarabel
    takes over) on infeasible rows or after ``MAX_CHANGES`` changes.
    ``balls`` (:class:`_BallRow`): rows that stand for tolerance balls,
    held on their spheres when in the working set (:func:`_on_spheres`, the
    row moved to the tangent there) and moved to the tangent at the step's
    sample when it leaves the ball; the method then goes on from the new
    rows. ``start`` is unused (kept for the callers' warm starts).
    """
    del start
    for k in np.flatnonzero(rows.equal):  # oriented so that each is added as violated
        if float(rows.vals[k] @ factor.step[rows.cols[k]]) > rows.rhs[k]:
            rows.vals[k], rows.rhs[k] = -rows.vals[k], -rows.rhs[k]
    work: list[int] = []
    u, y = factor.step.copy(), np.zeros(0)
    changes = rounds = 0
    pending = list(np.flatnonzero(rows.equal))
    # Each violated row joins about once; MAX_CHANGES more for the rest.
    limit = MAX_CHANGES + 4 * int(np.count_nonzero(rows.values(u) < rows.rhs - tol))
    while changes <= limit and rounds <= BALL_ROUNDS:
        if pending:
            p = int(pending.pop(0))
        else:
            _balls_outside(rows, u, balls, work, tol)
            slack = rows.values(u) - rows.rhs
            slack[work] = np.inf
            p = int(np.argmin(slack)) if len(slack) else -1
            if p < 0 or slack[p] >= -tol:
                found = _held_exactly(factor, rows, work, balls, tol)
                if found is None:
                    return None
                if found[0] is not None:
                    return found[0], work
                u, y = found[1], found[2]
                rounds += 1
                continue
        step = _raise_row(factor, rows, u, list(work), y, p)
        if step is None:
            return None
        u, work, y, made = step
        changes += made
    return None


def _held_exactly(factor: _Factor, rows: _Rows, work: list, balls, tol: float):
    """The working set's exact solution, balls on their spheres.

    Returns ``(u, None, None)`` if it is the QP's optimum; ``(None, u, y)``
    if the method goes on from there (the balls' rows moved, or rows left
    whose multipliers turned negative once the balls sat on their spheres:
    ``work`` shrinks in place); None if the rows are dependent.
    """
    while True:
        idx = np.array(work, np.intp)
        try:
            u, y = _equality_solve(factor, rows, idx, balls)
        except np.linalg.LinAlgError:
            return None
        signed = np.where(rows.equal[idx], np.inf, y) if len(idx) else y
        if not len(idx) or signed.min() >= -1e-9 * max(float(np.abs(y).max()), 1e-300):
            break
        del work[int(np.argmin(signed))]
    moved = _balls_outside(rows, u, balls, work, tol)
    slack = rows.values(u) - rows.rhs
    slack[idx] = np.inf
    if not moved and (not len(slack) or slack.min() >= -tol):
        return u, None, None
    return None, u, np.where(rows.equal[idx], y, np.maximum(y, 0.0)) if len(y) else y


class _Stepper:
    """The constrained step of the damped model at one iterate (active set, or Clarabel)."""

    def __init__(self, system, fixed: np.ndarray, clearance: float, n: int, d: int,
                 extent: float):
        from laptraj.solvers import qp

        self.qp = qp
        self.system = system
        self.convex = dataclasses.replace(system, obstacles=(), kinds=None)
        self.fixed = fixed
        self.clearance = clearance
        self.held = np.zeros(n * d, dtype=bool)
        self.held[(fixed[:, None] * d + np.arange(d)).ravel()] = True
        self.tol = 1e-14 * extent
        self.active = [np.zeros(0, np.intp) for _ in system.obstacles]

    def meets(self, points) -> bool:
        """:func:`meets`, with exact segment distances only for segments that may be near."""
        if not all(v.amount <= ACCEPT_SLACK * v.slack
                   for v in worst(self.convex, points).values()):
            return False
        from laptraj.constraints.check import RELATIVE

        clearance = self.system.clearance
        for ob in self.system.obstacles:
            near = np.flatnonzero(_lower_bounds(points, ob, self.system.closed) <= clearance)
            if not len(near):
                continue
            dist = _segment_subset(points, ob, near, self.system.closed)[0]
            slack = RELATIVE * max(clearance, _obstacle_size(ob))
            if clearance - float(dist.min()) > ACCEPT_SLACK * slack:
                return False
        return True

    def _halfspaces(self, at, last_step):
        """The obstacles linearised at ``at`` (segments near them, and all linearised before)."""
        from laptraj.solvers.obstacles import linearise

        obstacles = self.system.obstacles
        if not obstacles:
            return None
        n, d = at.shape
        closed = self.system.closed
        m = n if closed else n - 1
        segments = []
        for k, ob in enumerate(obstacles):
            margin = self.clearance + max(_obstacle_size(ob), 4.0 * last_step)
            near = np.union1d(np.flatnonzero(_lower_bounds(at, ob, closed) < margin),
                              self.active[k])
            dist, nearest, t = _segment_subset(at, ob, near, closed)
            self.active[k] = np.union1d(self.active[k], near[dist < margin])
            full = (np.full(m, np.inf), np.zeros((m, d)), np.zeros(m))
            full[0][near], full[1][near], full[2][near] = dist, nearest, t
            segments.append(full)
        return linearise(at, obstacles, self.clearance, self.active, closed, segments)

    def active_step(self, points, factor: _Factor, last_step):
        """``(trial or None, QP solves, whether the active set decided)``.

        The exact minimiser of the damped model under every constraint
        (:func:`_active_set`), the obstacles linearised at ``points`` and,
        when the result is not clear of them, again at the result (rows
        added, at most ``RELINEARISE`` times), as :meth:`step` does.
        """
        n, d = points.shape
        rows, balls = _step_rows(self.system, points, self.held,
                                 self._halfspaces(points, last_step))
        work: list = []
        for solves in range(1, RELINEARISE + 2):
            found = _active_set(factor, rows, self.tol, work, balls)
            if found is None:
                return None, solves, False
            u, work = found
            trial = self._polished(points, points + u.reshape(n, d))
            if self.meets(trial):
                return trial, solves, True
            if not self.system.obstacles:
                return None, solves, True
            rows = rows.join(_halfspace_rows(self._halfspaces(trial, last_step), points,
                                             self.held).unique())
        return None, RELINEARISE + 1, True

    def _polished(self, points, trial):
        from laptraj.solvers.constrained import polish

        trial = polish(self.system, trial, self.fixed)
        trial[self.fixed] = points[self.fixed]
        return trial

    def _problem(self, points):
        qp, system = self.qp, self.system
        n = len(points)
        return qp.Problem(points, np.zeros(n), np.zeros(n), np.ones(n, dtype=bool),
                          fixed=self.fixed, fixed_targets=points[self.fixed],
                          balls=system.balls, regions=system.regions,
                          directions=system.directions, bounds=system.bounds)

    def step(self, points, least_squares, last_step):
        """A feasible trial point from Clarabel and the number of QP solves; None when none
        was found."""
        from laptraj.errors import ConstraintError, SolverError

        problem = self._problem(points)
        at = points
        solves = 0
        halfspaces = None
        for _ in range(RELINEARISE + 1):
            halfspaces = _join(halfspaces, self._halfspaces(at, last_step))
            try:
                trial, _ = self.qp.solve(problem, halfspaces, least_squares)
            except (ConstraintError, SolverError):
                return None, solves + 1
            solves += 1
            trial = self._polished(points, trial)
            if self.meets(trial):
                return trial, solves
            if not self.system.obstacles:
                return None, solves
            at = trial
        return None, solves


def _obstacle_size(ob) -> float:
    """The radius of a ball around the obstacle's centre that contains it."""
    if ob.shape == "sphere":
        return float(ob.radius)
    return 0.5 * float(np.linalg.norm(ob.hi - ob.lo))


def _lower_bounds(points, ob, closed: bool) -> np.ndarray:
    """A lower bound of every segment's distance to the obstacle (its enclosing ball's)."""
    p1 = np.roll(points, -1, axis=0)
    p0 = points
    if not closed:
        p0, p1 = p0[:-1], p1[:-1]
    centre = ob.center if ob.shape == "sphere" else 0.5 * (ob.lo + ob.hi)
    half = 0.5 * np.linalg.norm(p1 - p0, axis=1)
    return np.linalg.norm(0.5 * (p0 + p1) - centre, axis=1) - half - _obstacle_size(ob)


def _segment_subset(points, ob, idx, closed: bool):
    """:func:`~laptraj.solvers.obstacles.segment_distances` of the segments ``idx`` only."""
    from laptraj.solvers.obstacles import segment_distances

    n, d = points.shape
    if not len(idx):
        return np.zeros(0), np.zeros((0, d)), np.zeros(0)
    pairs = np.empty((2 * len(idx), d))
    pairs[0::2] = points[idx]
    pairs[1::2] = points[(idx + 1) % n]
    dist, nearest, t = segment_distances(pairs, ob)
    return dist[0::2], nearest[0::2], t[0::2]


def _factored_step(band, grad, damping, u: int, work: np.ndarray):
    """:func:`.normal._damped_step` keeping the factorization: ``(step, predicted, factor)``.

    The same LAPACK calls as ``dpbsv`` (``dpbtrf``, ``dpbtrs``), so the same
    step; ``(None, 0, None)`` when the damped matrix is not positive definite.
    """
    from scipy.linalg import lapack

    np.copyto(work, band)
    work[u] += damping.value * damping.weights
    factor, info = lapack.dpbtrf(work, overwrite_ab=1)
    if info != 0:
        return None, 0.0, None
    solution, info = lapack.dpbtrs(factor, -grad[:, None])
    if info != 0 or not np.all(np.isfinite(solution)):
        return None, 0.0, None
    step = solution[:, 0]
    predicted = float(-grad @ step + damping.value * (step * damping.weights) @ step)
    return step, predicted, factor


def _join(old, new):
    """The rows of two sets of half-spaces together (each an inner bound of the free space)."""
    if old is None or new is None:
        return new if old is None else old
    from laptraj.solvers.qp import Halfspaces

    return Halfspaces(*(np.concatenate([getattr(old, f), getattr(new, f)])
                        for f in ("index", "normals", "offsets", "other", "t")))


def _descend(start, reference, system, free, sqrt_mu, max_iterations, tolerance):
    """Constrained Levenberg-Marquardt from a feasible ``start`` (n, d); ``(result, report)``."""
    n, d = start.shape
    fixed = np.flatnonzero(~free)
    terms = _reference_terms(reference)
    normal = _NormalEquations(n, d, free)
    margin = 1e-10 * max(system.clearance, 1e-300)
    extent = max(float(np.max(np.ptp(start, axis=0))), 1e-300)
    stepper = _Stepper(system, fixed, system.clearance + margin, n, d, extent)
    points = start.copy()  # (n, d)
    begin = _start(_columns(points), terms, sqrt_mu, normal)
    cost, fixed_part, floor = begin[0], begin[1], begin[5]
    report = _ConstrainedReport(cost=cost)
    if cost - fixed_part <= floor:
        report.converged, report.stop = True, "cost at its rounding floor"
        return points, report
    lm = _ConstrainedDescent(points, begin, terms, normal, stepper, sqrt_mu)
    while report.iterations < max_iterations:
        lm.build()
        report.iterations += 1
        step, predicted, factor = _factored_step(lm.band, lm.grad, lm.damping, normal.u,
                                                 normal.work)
        trial, predicted, kind = lm.feasible_trial(step, predicted, factor, report)
        if trial is None:
            lm.damping.rejected()
            if lm.damping.value > _MAX_DAMPING:
                report.converged = True
                report.stop = "no feasible step lowers the cost beyond rounding"
                break
            continue
        if _stopped(report, lm.try_step(trial, predicted, kind, tolerance, report)):
            break
    report.cost = lm.cost
    return lm.points, report


class _ConstrainedDescent:
    """The state of one :func:`_descend` between iterations (``fresh``: linearize again)."""

    def __init__(self, points, begin, terms, normal, stepper, sqrt_mu):
        n, d = points.shape
        (self.cost, self.fixed_part, self.edges, _, self.magnitude, self.floor,
         self.damping) = begin
        self.points, self.terms, self.normal, self.sqrt_mu = points, terms, normal, sqrt_mu
        self.stepper, self.system = stepper, stepper.system
        self.cone_on = d > 2
        self.curvature = np.full(n - 2, _CONE_INITIAL)
        self.fresh = True
        self.slow = 0
        self.last_decrease = math.inf
        self.last_step = 0.0
        self.conditioned = 0.0  # a floor of the damping, see feasible_trial
        self.extent = max(float(np.max(np.ptp(points, axis=0))), 1e-300)
        self.lin: Any = None
        self.cone: Any = None
        self.band: Any = None
        self.grad: Any = None

    def build(self) -> None:
        """The damped system at the current points (the cone curvature as it stands)."""
        if self.fresh:
            self.lin = _linearize(self.edges, self.terms, self.sqrt_mu)
            self.cone = _cone(self.edges, self.terms) if self.cone_on else None
            self.fresh = False
        lin, cone = self.lin, self.cone
        extra = _cone_blocks(cone, self.curvature) if cone is not None else None
        self.band, self.grad, diag = self.normal.assemble_edges(lin.x, lin.y, lin.r, extra,
                                                                None)
        self.damping.rescale(diag)

    def feasible_trial(self, step, predicted, factor, report):
        """The model step if it meets the constraints, else the constrained model's minimiser.

        Returns ``(trial or None, predicted decrease, kind)``, ``kind`` the
        step's maker: ``"model"`` (the unconstrained step), ``"active"`` (the
        exact active-set QP) or ``"clarabel"`` (the interior-point QP, when
        the active set gives up). No trial when the damped matrix is not
        positive definite (in rounding; d >= 3 at tiny damping, where torsion
        is free): the damping grows, as in :mod:`.lm`.
        """
        n, d = self.points.shape
        points = self.points
        if step is None:
            return None, predicted, "model"
        trial = points + step.reshape(n, d)
        if self.stepper.meets(trial):
            return trial, predicted, "model"
        model = _Factor(factor, step, self.band, self.normal.u,
                        self.damping.value * self.damping.weights, self.grad)
        trial, solves, decided = self.stepper.active_step(points, model, self.last_step)
        report.qp_solves += solves
        if decided:
            if trial is not None:
                predicted = self._predicted(trial - points)
            return trial, predicted, "active"
        if self.damping.value < ILL_CONDITIONED:
            # The damped matrix is nearly singular along the similarity
            # motions eq 21 does not see: the step is rejected and the
            # damping grows, as for an indefinite matrix, and stays above
            # this value for a while (halved at each accepted step).
            self.conditioned = max(self.conditioned, 4.0 * self.damping.value)
            return None, predicted, "model"
        return self._clarabel_trial(step, report)

    def _predicted(self, move):
        """The decrease the undamped model predicts for ``move``: ``-2 g.u - u^T A u``."""
        from scipy.linalg import blas

        u = move.ravel()
        Au = blas.dsbmv(self.normal.u, 1.0, self.band, u)
        return float(-2.0 * (self.grad @ u) - u @ Au)

    def _clarabel_trial(self, step, report):
        """The constrained model's minimiser through Clarabel; as :meth:`feasible_trial`."""
        points, damping = self.points, self.damping
        cone = self.cone
        J, r = _jacobian(self.lin, cone, self.curvature if cone is not None else None)
        extent = self.extent
        scale = extent * 1e-6 if step is None else float(np.abs(step).max())
        ls = self.stepper.qp.LeastSquares(J, r, damping.value * damping.weights,
                                          scale=max(scale, 1e-12 * extent))
        trial, solves = self.stepper.step(points, ls, self.last_step)
        report.qp_solves += solves
        report.clarabel_solves += solves
        predicted = 0.0
        if trial is not None:
            move = trial - points
            predicted = self.cost - ls.value(move) + float(
                (damping.value * damping.weights) @ (move.ravel() ** 2))
        return trial, predicted, "clarabel"

    def try_step(self, trial, predicted, kind, tolerance, report):
        """Take ``trial`` if it lowers the true cost; why the descent stops, or None."""
        move = trial - self.points
        parts = _cost_parts(_columns(trial), self.terms, self.sqrt_mu)[:3]
        shown: Any = None
        if self.cone is not None:
            x, y = self.lin.x, self.lin.y
            angle_rows = np.stack((-x[:1], x[:1] - y[:1], y[:1]), axis=1)
            shown = _cone_curvature(self.cone, self.terms, angle_rows, _columns(move))
        if parts[0] < self.cost:
            return self._accept(trial, move, parts, predicted, kind, shown, tolerance,
                                report)
        return self._reject(predicted, kind, shown)

    def _accept(self, trial, move, parts, predicted, kind, shown, tolerance, report):
        trial_cost, trial_fixed, trial_edges = parts
        decrease = self.cost - trial_cost
        self.damping.accepted(decrease / predicted if predicted > 0 else 0.0)
        self.damping.value = max(self.damping.value, self.conditioned)
        self.conditioned *= 0.5
        self.points, self.cost, self.fixed_part, self.edges = (trial, trial_cost, trial_fixed,
                                                               trial_edges)
        report.constrained_steps += kind != "model"
        self.last_step = float(np.abs(move).max())
        self.fresh = True
        if self.cone_on:
            self.curvature = np.maximum(shown, _CONE_DECAY * self.curvature)
        variable = self.cost - self.fixed_part
        if variable <= 100.0 * self.floor:
            self.floor = float(np.sum(np.add(*_rounding(self.edges, self.terms, self.sqrt_mu,
                                                        self.magnitude))))
        enough = max(tolerance, QP_TOLERANCE) if kind == "clarabel" else tolerance
        self.slow, _, stop = _accepted_stop(decrease, variable, self.floor, self.last_decrease,
                                            self.slow, enough)
        self.last_decrease = decrease
        return stop

    def _reject(self, predicted, kind, shown):
        self.floor, noise = _cost_noise(self.edges, self.terms, self.sqrt_mu, self.magnitude,
                                        self.lin.r, self.cost)
        if kind == "clarabel":
            noise = max(noise, QP_TOLERANCE * self.cost)
        if predicted <= noise or self.damping.value > _MAX_DAMPING:
            return "no feasible step lowers the cost beyond rounding"
        if self.cone_on and np.any(shown > self.curvature):
            self.curvature = np.maximum(shown, self.curvature)
        self.damping.rejected()
        return None


def arap_constrained(start, reference, system, fixed, sqrt_mu, max_iterations, tolerance,
                     unconstrained):
    """Relaxed ARAP from a ``start`` meeting every constraint of ``system``.

    ``unconstrained(start)`` is the exact solver without the inequality
    constraints, ``(result, report)``; its result is kept when it meets
    every constraint (the constraints are then inactive at a local
    optimum). Otherwise the constrained descent runs from ``start``. Returns
    ``(result, report)``; the result meets every constraint and its cost is
    never above the start's.
    """
    n = len(start)
    free = np.ones(n, dtype=bool)
    free[fixed] = False
    result, report = unconstrained(start)
    if meets(system, result):
        return result, report
    if not meets(system, start):
        # Never expected after laplace; the final check names the constraint.
        return start.copy(), _ConstrainedReport(converged=True, stop="start outside the "
                                                "constraints")
    constrained, again = _descend(start, reference, system, free, sqrt_mu, max_iterations,
                                  tolerance)
    again.iterations += report.iterations
    return constrained, again
