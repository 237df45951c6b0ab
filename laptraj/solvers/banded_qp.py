"""laptraj's convex problems as banded cone QPs, solved by :mod:`laptraj.solvers.ipm`.

A :class:`laptraj.solvers.qp.Problem` (the Laplacian objective, or a
:class:`~laptraj.solvers.qp.LeastSquares` one, with its diagonal term)
under its fixed samples, directions, regions, bounds,
tolerance balls and half-spaces becomes, in the scaled displacements
``y = (P' - P) / s`` of the free samples (``s`` the problem's length scale,
the held samples eliminated)::

    1/2 ||M y + m0||^2 + 1/2 y^T Q y + q^T y  =  kappa * objective(P')

with ``kappa = g^3 / (2 s^2)`` for the Laplacian (``M = g^1.5 L`` over the
free columns, ``g`` the number of samples: the objective of a displacement
spread over the path is then of order one) and ``kappa = 1 / (2 F_0)`` for a
least-squares objective (``F_0`` its value at zero displacement). Every row
touches one sample or two neighbours; ``M``'s rows (the Laplacian's, or
relaxed ARAP's Jacobian) three, so the Newton systems are banded in the
sample order (a loop's samples in the interleaved order
:func:`laptraj.solvers.banded.interleaved_order`, which makes its band
ordinary). Only numpy and LAPACK: no sparse matrices on the Laplacian path.

A tolerance ball of radius 0 and a region of zero width in a coordinate
have no interior: they become equality rows. Rows that touch held samples
only are checked and dropped.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from laptraj.errors import ConstraintError
from laptraj.solvers import ipm

INFEASIBLE = "the constraints cannot all be met at once"
#: The normal equations (banded Cholesky, several times faster than the
#: augmented LU) are used while ``eps * cond(M^T M)`` (estimated from the
#: longest free stretch: pessimistic, the constraints' terms add to it) is
#: below this, refined against the unsquared operator. Measured on the
#: constraints benchmark's problem at n = 1e4 (estimate 0.37): the optimum
#: agrees with Clarabel's to 1.9e-13 in objective (the augmented LU: 3.4e-12),
#: 3x faster. Beyond it, or when the Cholesky fails, the augmented LU.
NORMAL_LIMIT = 1.0


@dataclasses.dataclass
class _Cols:
    """The unknowns: free columns of the sample-major ``(n d)`` vector and their band order."""

    n: int
    d: int
    free: np.ndarray          # (n d,) bool
    column: np.ndarray        # (n d,) free index or -1
    y_fixed: np.ndarray       # (n d,) scaled displacement of the held columns
    pos: np.ndarray           # (n,) band position of each sample

    @property
    def nfree(self) -> int:
        return int(self.free.sum())

    def sample_cols(self, idx: np.ndarray) -> np.ndarray:
        """``(len(idx), d)`` full column indices of samples ``idx``."""
        return np.asarray(idx, np.intp)[:, None] * self.d + np.arange(self.d)


def columns(problem, scale: float, order: np.ndarray | None = None) -> _Cols:
    """The free columns of ``problem`` and the held ones' displacement over ``scale``."""
    P = problem.reference
    n, d = P.shape
    free = np.ones(n * d, dtype=bool)
    y_fixed = np.zeros(n * d)
    if len(problem.fixed):
        cols = (np.asarray(problem.fixed)[:, None] * d + np.arange(d)).ravel()
        free[cols] = False
        y_fixed[cols] = (problem.fixed_targets - P[problem.fixed]).ravel() / scale
    column = np.full(n * d, -1, dtype=np.intp)
    column[free] = np.arange(int(free.sum()))
    pos = np.arange(n) if order is None else np.argsort(order)
    return _Cols(n, d, free, column, y_fixed, pos)


def reduce_rows(cols: _Cols, full_cols, vals, rhs, anchor, kind: str | None):
    """Rows ``A y (=|<=) rhs`` over full columns as :class:`ipm.Rows` over the free ones.

    The held columns' part moves to the right-hand side; a row left with
    no free entry is dropped, and must hold by itself (``kind`` ``"eq"`` or
    ``"le"``; else :class:`ConstraintError`). Returns ``(rows, kept mask)``.
    """
    width = max(int(np.size(full_cols)) // max(len(rhs), 1), 1)
    full_cols = np.asarray(full_cols, np.intp).reshape(len(rhs), width)
    vals = np.asarray(vals, float).reshape(len(rhs), width)
    mapped = cols.column[full_cols]
    held = mapped < 0
    rhs = np.asarray(rhs, float) - np.sum(np.where(held, vals * cols.y_fixed[full_cols], 0.0),
                                          axis=1)
    vals = np.where(held, 0.0, vals)
    keep = ~held.all(axis=1) if held.size else np.zeros(len(rhs), dtype=bool)
    miss = np.abs(rhs[~keep]) if kind == "eq" else -rhs[~keep]
    size = max(1.0, float(np.abs(rhs).max(initial=0.0)))
    if kind is not None and len(miss) and float(miss.max()) > 1e-9 * size:
        raise ConstraintError(f"{INFEASIBLE} (a row on held samples only is violated)")
    first = np.argmax(~held, axis=1) if held.size else np.zeros(0, np.intp)
    pad = mapped[np.arange(len(rhs)), first]
    mapped = np.where(held, pad[:, None], mapped)
    return ipm.Rows(mapped[keep], vals[keep], rhs[keep], np.asarray(anchor)[keep]), keep


def direction_rows(directions, P: np.ndarray, pos: np.ndarray):
    """``(zero, sign)`` row data of the directions (``w = p_{i+1} - p_i``, unscaled rhs).

    Zero rows ``b_m . (y_j - y_i) = -b_m . dp`` for an orthonormal complement
    ``b_m`` of ``u``; a sign row ``-u . (y_j - y_i) <= u . dp``.
    """
    from laptraj.solvers.qp import _complement

    n, d = P.shape
    zero: list = [[], [], [], []]
    sign: list = [[], [], [], []]
    for dr in directions:
        i, j = dr.index, (dr.index + 1) % n
        cols = np.concatenate([j * d + np.arange(d), i * d + np.arange(d)])
        dp = P[j] - P[i]
        anchor = min(pos[i], pos[j])
        for b in _complement(dr.unit).T:
            for part, value in zip(zero, (cols, np.concatenate([b, -b]), -b @ dp, anchor),
                                   strict=True):
                part.append(value)
        for part, value in zip(sign, (cols, np.concatenate([-dr.unit, dr.unit]),
                                      dr.unit @ dp, anchor), strict=True):
            part.append(value)
    return [_stack(zero, 2 * d), _stack(sign, 2 * d)]


def _stack(parts, width: int):
    if not parts[2]:
        return (np.zeros((0, width), np.intp), np.zeros((0, width)), np.zeros(0),
                np.zeros(0, np.intp))
    return (np.array(parts[0]), np.array(parts[1]), np.array(parts[2], float),
            np.array(parts[3], np.intp))


def box_rows(problem, pos: np.ndarray):
    """``(zero, sign)`` row data of the regions and bounds (one column each, unscaled rhs).

    ``y <= hi - P`` and ``-y <= P - lo``; a coordinate with ``lo == hi`` is
    the equality ``y = lo - P``.
    """
    P = problem.reference
    n, d = P.shape
    boxes = [(np.array([r.index]), r.lo, r.hi) for r in problem.regions]
    if problem.bounds is not None:
        boxes.append((np.arange(n), problem.bounds.lo, problem.bounds.hi))
    zero: list = [[], [], [], []]
    sign: list = [[], [], [], []]
    for idx, lo, hi in boxes:
        lo_b, hi_b = np.broadcast_to(lo, (len(idx), d)), np.broadcast_to(hi, (len(idx), d))
        cols = idx[:, None] * d + np.arange(d)
        anchor = np.broadcast_to(pos[idx][:, None], (len(idx), d))
        flat = lo_b == hi_b
        for part, value in zip(zero, (cols[flat], np.ones(int(flat.sum())),
                                      (lo_b - P[idx])[flat], anchor[flat]), strict=True):
            part.append(value)
        open_ = ~flat
        for part, value in zip(sign, (np.concatenate([cols[open_], cols[open_]]),
                                      np.concatenate([np.ones(int(open_.sum())),
                                                      -np.ones(int(open_.sum()))]),
                                      np.concatenate([(hi_b - P[idx])[open_],
                                                      (P[idx] - lo_b)[open_]]),
                                      np.concatenate([anchor[open_], anchor[open_]])),
                               strict=True):
            part.append(value)
    return [_concat(zero), _concat(sign)]


def _concat(parts):
    if not parts[0]:
        return (np.zeros((0, 1), np.intp), np.zeros((0, 1)), np.zeros(0), np.zeros(0, np.intp))
    return (np.concatenate(parts[0])[:, None], np.concatenate(parts[1])[:, None],
            np.concatenate(parts[2]), np.concatenate(parts[3]))


def halfspace_rows(halfspaces, P: np.ndarray, pos: np.ndarray):
    """Row data ``-n . y_pt <= n . P_pt - h`` of the half-spaces (unscaled rhs)."""
    n, d = P.shape
    idx = np.asarray(halfspaces.index, np.intp)
    other = idx if halfspaces.other is None else np.asarray(halfspaces.other, np.intp)
    t = np.zeros(len(idx)) if halfspaces.t is None else np.asarray(halfspaces.t, float)
    normals = np.asarray(halfspaces.normals, float)
    cols = np.concatenate([idx[:, None] * d + np.arange(d), other[:, None] * d + np.arange(d)],
                          axis=1)
    vals = np.concatenate([-(1 - t)[:, None] * normals, -t[:, None] * normals], axis=1)
    rhs = np.einsum("ij,ij->i", normals, halfspaces.points(P)) - halfspaces.offsets
    return cols, vals, rhs, np.minimum(pos[idx], pos[other])


def laplacian_rows(problem, cols: _Cols, c: float):
    """``M = c kron(L, I_d)`` over the kept rows, ``m0`` its held columns' part.

    Each row touches its sample and its two neighbours (wrapped on a loop;
    a missing neighbour at an open end is padding).
    """
    n, d = cols.n, cols.d
    rows = np.flatnonzero(problem.rows)
    prev, nxt = rows - 1, rows + 1
    a, b = problem.a[rows], problem.b[rows]
    if problem.closed:
        prev, nxt = prev % n, nxt % n
    else:
        a = np.where(prev >= 0, a, 0.0)
        b = np.where(nxt < n, b, 0.0)
        prev, nxt = np.where(prev >= 0, prev, rows), np.where(nxt < n, nxt, rows)
    j = np.arange(d)
    full = np.stack([rows[:, None] * d + j, prev[:, None] * d + j, nxt[:, None] * d + j],
                    axis=2).reshape(-1, 3)
    vals = c * np.stack([np.ones(len(rows)), -a, -b], axis=1).repeat(d, axis=0)
    anchor = np.repeat(cols.pos[rows], d)
    m0 = np.sum(np.where(cols.free[full], 0.0, vals * cols.y_fixed[full]), axis=1)
    reduced, keep = reduce_rows(cols, full, vals, np.zeros(len(full)), anchor, None)
    reduced.rhs = m0[keep]
    return reduced


def least_squares_rows(least_squares, cols: _Cols, scale: float, root: float):
    """``M = J s / sqrt(F_0)`` over the free columns, ``m0 = (r + J u_held) / sqrt(F_0)``."""
    J = least_squares.J.tocsr()
    J.sort_indices()
    counts = np.diff(J.indptr)
    width = max(int(counts.max(initial=1)), 1)
    R = J.shape[0]
    slot = np.arange(J.nnz) - np.repeat(J.indptr[:-1], counts)
    row = np.repeat(np.arange(R), counts)
    full = np.zeros((R, width), np.intp)
    vals = np.zeros((R, width))
    first = np.zeros(R, np.intp)
    first[counts > 0] = J.indices[J.indptr[:-1][counts > 0]]
    full[:] = first[:, None]
    full[row, slot] = J.indices
    vals[row, slot] = J.data * (scale / root)
    samples = cols.pos[full // cols.d]
    anchor = (samples.min(axis=1) + samples.max(axis=1)) // 2
    m0 = np.asarray(least_squares.r, float) / root + np.sum(
        np.where(cols.free[full], 0.0, vals * cols.y_fixed[full]), axis=1)
    reduced, keep = reduce_rows(cols, full, vals, np.zeros(R), anchor, None)
    reduced.rhs = m0[keep]
    return reduced, samples.max(axis=1) - samples.min(axis=1)


def quadratic_terms(problem, cols: _Cols, least_squares, scale: float, kappa: float):
    """``Q`` as ``(rows, cols, vals)``, ``q`` over the free unknowns and a constant.

    A least-squares objective's ``diag`` times ``kappa`` in the scaled
    unknowns (soft targets are rows of ``M``: :func:`soft_rows`).
    """
    diag = np.zeros(problem.reference.size)
    if least_squares is not None and least_squares.diag is not None:
        diag = 2.0 * kappa * scale**2 * np.asarray(least_squares.diag, float)
    on = np.flatnonzero(cols.free & (diag != 0))
    at = cols.column[on].astype(np.intp)
    return (at, at.copy(), diag[on]), np.zeros(cols.nfree), 0.0


def soft_rows(problem, cols: _Cols, c: float, scale: float) -> ipm.Rows:
    """Soft targets as rows of ``M``: ``c w (y_i + (P_i - t_i) / s)`` per coordinate.

    As residual rows (not a diagonal and a linear term) the objective has
    no constant to cancel: ``(omega w)^2 ||p_i - t_i||^2`` in the same scale
    as the Laplacian rows.
    """
    d = cols.d
    full = cols.sample_cols(problem.soft).ravel()
    w = c * np.repeat(problem.soft_penalties, d) if len(problem.soft) else np.zeros(0)
    miss = (problem.reference[problem.soft] - problem.soft_targets).ravel() / scale if len(
        problem.soft) else np.zeros(0)
    anchor = np.repeat(cols.pos[problem.soft], d)
    rows, keep = reduce_rows(cols, full[:, None], w[:, None], np.zeros(len(full)), anchor, None)
    rows.rhs = (w * miss)[keep]
    return rows


def ball_cones(problem, cols: _Cols, scale: float):
    """The balls' cones ``(cone columns (k, d), constants (k, d + 1))`` and equality rows.

    A ball of radius 0 is the equality ``y_i = (c - P_i) / s`` (its row data
    unscaled, as the other rows'); a ball on a held sample is checked and dropped.
    """
    P = problem.reference
    d = P.shape[1]
    cone_cols: list = []
    hc: list = []
    eq: list = [[], [], [], []]
    for ball in problem.balls:
        i = ball.index
        full = cols.sample_cols(np.array([i]))[0]
        if not cols.free[full].any():
            miss = float(np.linalg.norm(P[i] + scale * cols.y_fixed[full] - ball.center))
            if miss > ball.radius + 1e-9 * max(ball.radius, scale):
                raise ConstraintError(f"{INFEASIBLE} (a held sample lies outside its "
                                      "tolerance ball)")
            continue
        if ball.radius <= 0:
            for part, value in zip(eq, (full, np.ones(d), ball.center - P[i],
                                        np.full(d, cols.pos[i])), strict=True):
                part.append(value)
            continue
        cone_cols.append(cols.column[full])
        hc.append(np.concatenate([[ball.radius], P[i] - ball.center]) / scale)
    zero = ((np.concatenate(eq[0])[:, None], np.concatenate(eq[1])[:, None],
             np.concatenate(eq[2]), np.concatenate(eq[3])) if eq[0] else _concat([[]] * 4))
    return (np.array(cone_cols, np.intp).reshape(-1, d),
            np.array(hc, float).reshape(-1, d + 1), zero)


def _join(parts: list) -> ipm.Rows:
    """One :class:`ipm.Rows` from several (padded to the widest)."""
    width = max((p.cols.shape[1] for p in parts), default=1)

    def pad(a, fill):
        extra = width - a.shape[1]
        return np.concatenate([a, np.broadcast_to(fill, (a.shape[0], extra))], axis=1)

    return ipm.Rows(
        np.concatenate([pad(p.cols, p.cols[:, :1]) for p in parts]).astype(np.intp),
        np.concatenate([pad(p.vals, 0.0) for p in parts]),
        np.concatenate([p.rhs for p in parts]),
        np.concatenate([np.asarray(p.anchor, np.intp) for p in parts]))


@dataclasses.dataclass
class Built:
    """A problem as a :class:`ipm.ConeQP` and what maps its solution back."""

    qp: ipm.ConeQP
    cols: _Cols
    scale: float
    kappa: float
    halfspaces: slice        # the half-space rows among the linear ones
    halfspace_kept: np.ndarray


def build(problem, halfspaces=None, least_squares=None) -> Built:
    """The scaled banded cone QP of ``problem`` (see the module docstring).

    Everything but the half-spaces is built once per Laplacian problem (kept
    on the problem object, like :func:`laptraj.solvers.qp._rows`): every
    right-hand side is proportional to ``1 / s``, so a solve with another
    length scale ``s`` rescales them.
    """
    from laptraj.solvers.qp import _length_scale

    scale = _length_scale(problem, halfspaces)
    if least_squares is not None:
        scale = max(scale, float(least_squares.scale))
    if least_squares is None:
        base = problem.__dict__.get("_banded")
        if base is None:
            base = problem.__dict__["_banded"] = _base(problem, None, scale)
    else:
        base = _base(problem, least_squares, scale)
    r = base.scale / scale
    b = base.qp
    cols = dataclasses.replace(base.cols, y_fixed=base.cols.y_fixed * r)
    G = dataclasses.replace(b.G, rhs=b.G.rhs * r)
    first, kept = len(G), np.zeros(0, dtype=bool)
    if halfspaces is not None and len(halfspaces.index):
        rows, kept = _reduce(cols, halfspace_rows(halfspaces, problem.reference, cols.pos),
                             scale, "le")
        G = _join([G, rows])
    qp = dataclasses.replace(b, M=dataclasses.replace(b.M, rhs=b.M.rhs * r), q=b.q * r,
                             E=dataclasses.replace(b.E, rhs=b.E.rhs * r), G=G, hc=b.hc * r,
                             const=b.const * r * r)
    return Built(qp, cols, scale, base.kappa * r * r, slice(first, len(G)), kept)


def _base(problem, least_squares, scale: float, order: np.ndarray | None = None) -> Built:
    """The cone QP of everything but the half-spaces at the length scale ``scale``."""
    from laptraj.solvers.banded import interleaved_order
    from laptraj.solvers.qp import _ls_norm, g_norm

    P = problem.reference
    n = len(P)
    if order is None and problem.closed:
        order = interleaved_order(n)
    cols = columns(problem, scale, order)
    g = g_norm(n)
    if least_squares is None:
        kappa = g**3 / (2.0 * scale**2)
        M = _join([laplacian_rows(problem, cols, g**1.5),
                   soft_rows(problem, cols, g**1.5, scale)])
    else:
        norm = _ls_norm(least_squares)
        kappa = 1.0 / (2.0 * norm)
        M, span = least_squares_rows(least_squares, cols, scale, np.sqrt(norm))
        if order is None and span.size and span.max() > 4:
            # Rows that wrap around a loop: its interleaved order makes them a band.
            return _base(problem, least_squares, scale, interleaved_order(n))
    Q, q, const = quadratic_terms(problem, cols, least_squares, scale, kappa)
    cone_cols, hc, ball_zero = ball_cones(problem, cols, scale)
    dir_zero, dir_sign = direction_rows(problem.directions, P, cols.pos)
    box_zero, box_sign = box_rows(problem, cols.pos)
    E = _join([_reduce(cols, part, scale, "eq")[0] for part in (dir_zero, box_zero, ball_zero)])
    G = _join([_reduce(cols, part, scale, "le")[0] for part in (dir_sign, box_sign)])
    alpha = _alpha(problem, M, cols)
    size = float(np.sqrt(np.mean(np.sum(M.vals**2, axis=1)))) if len(M) else 1.0
    squared = np.finfo(float).eps * (2.0 * size / alpha) ** 2   # eps cond(M^T M)
    cone = ipm.ConeQP(cols.pos[np.flatnonzero(cols.free) // cols.d], M, Q, q, E, G,
                      cone_cols, hc, alpha, const, normal=bool(squared <= NORMAL_LIMIT),
                      refine=1 if squared <= 1e-4 else (2 if squared <= 1e-2 else 3),
                      cache={})
    return Built(cone, cols, scale, kappa, slice(len(G), len(G)), np.zeros(0, dtype=bool))


def _reduce(cols: _Cols, part, scale: float, kind: str):
    full, vals, rhs, anchor = part
    return reduce_rows(cols, full, vals, np.asarray(rhs, float) / scale, anchor, kind)


def _alpha(problem, M: ipm.Rows, cols: _Cols) -> float:
    """Bjorck's scale: an estimate of the smallest singular value of ``M``.

    A stretch of ``g`` samples between anchors (held samples, balls,
    regions) behaves like a second difference, smallest singular value
    about ``pi^2 / (2 g^2)`` (:func:`laptraj.solvers.banded._alpha`), times
    the rows' typical size.
    """
    from laptraj.solvers.banded import _alpha as stretch

    anchors = [np.asarray(problem.fixed, np.intp), np.array([b.index for b in problem.balls]),
               np.array([r.index for r in problem.regions])]
    idx = np.unique(np.concatenate(anchors).astype(np.intp) % max(cols.n, 1))
    if not len(idx):
        idx = np.array([0, cols.n - 1])
    size = float(np.sqrt(np.mean(np.sum(M.vals**2, axis=1)))) if len(M) else 1.0
    return max(size * stretch(cols.n, idx), 1e-300)


def solve(problem, halfspaces=None, least_squares=None):
    """``(points, info)`` by the banded interior-point method.

    Raises :class:`ipm.BandedKKTError` when a Newton system cannot be used;
    ``info["status"]`` other than ``"Solved"`` says why the iteration stopped.
    """
    from laptraj.solvers.blas_threads import one_blas_thread

    built = build(problem, halfspaces, least_squares)
    # The banded factorisations' tiny BLAS calls and the long dot products run
    # far faster on one thread (laptraj.solvers.blas_threads).
    with one_blas_thread():
        result = ipm.solve(built.qp)
    cols, s = built.cols, built.scale
    y = cols.y_fixed.copy()
    y[cols.free] = result.point.y
    P = problem.reference
    points = P + s * y.reshape(P.shape)
    if len(problem.fixed):
        points[problem.fixed] = problem.fixed_targets
    m = 0 if halfspaces is None else len(halfspaces.index)
    duals = np.zeros(m)
    if m:
        duals[built.halfspace_kept] = np.maximum(result.point.zl[built.halfspaces], 0.0)
        duals /= built.kappa * s
    info = {"iterations": result.iterations, "status": result.status,
            "solver": "banded interior point", "halfspace_duals": duals,
            "rows": len(built.qp.E) + len(built.qp.G) + built.qp.hc.size,
            "unknowns": built.qp.size}
    return points, info
