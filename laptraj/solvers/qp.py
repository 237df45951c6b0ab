"""The Laplacian objective under convex constraints.

:func:`solve` uses laptraj's banded interior-point method
(:mod:`laptraj.solvers.banded_qp`, :mod:`laptraj.solvers.ipm`); this module
holds the problem's data types and, as its fallback, the same problem
through Clarabel (:func:`solve_clarabel`), described below.

Minimises ``||L (P' - P)||^2`` (over the kept rows; plus soft rows
``sum (omega w_c)^2 ||p'_c - c||^2``) subject to exact equality rows,
tolerance balls ``||p'_i - c|| <= r`` (second-order cones), regions and
bounds (boxes), directions (``p'_{i+1} - p'_i = t u, t >= 0``) and any
half-spaces ``n . p'_i >= h`` (the linearised obstacles of
:mod:`laptraj.solvers.obstacles`).

The problem is scaled as measured in the project's numerics notes: the
unknowns are displacements divided by a characteristic length ``s`` (so they
are of order one instead of the coordinates' size), the samples held exactly
are eliminated, and the objective is normalised by its natural size
``s^2 / g^3`` (a displacement spread over ``g`` samples). Every matrix is
sparse and banded in the sample order (``L^T L`` spans five samples, every
constraint row one or two), so Clarabel's sparse LDL^T factorisation costs
O(n) time and memory per iteration; nothing ``n x n`` is ever dense.

Any other objective that is a sparse, banded least-squares form in the
displacements, ``||J (P' - P) + r||^2 + sum diag (P' - P)^2`` (a
:class:`LeastSquares`, such as one Gauss-Newton step of relaxed ARAP), is
solved under the same constraint rows by passing it to :func:`solve`.

Clarabel is an optional dependency (``pip install 'laptraj[constraints]'``),
imported only when the banded method falls back to it.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from laptraj._records import record
from laptraj.errors import ConstraintError, InputError, SolverError

INSTALL = "pip install 'laptraj[constraints]'  (or: pip install clarabel)"

#: Clarabel's tolerances: the optimum is checked against an independent
#: elimination to 1e-7 relative in objective (tests/unit/test_qp.py).
TOLERANCE = 1e-10
#: (objective normalisation, residual scaling) as powers of n, and whether
#: Clarabel refines its linear solves, tried in turn. Without refinement a
#: solve takes 40 % less time and moves the optimum by 1e-14 (n = 1000) to
#: 3e-12 (n = 1e4) relative in objective (measured on the constraints
#: benchmark's problem); at n = 1e4 it stops at the reduced tolerances on
#: about one obstacle linearisation in three, which refinement then solves.
SCALINGS = ((3.0, 1.5, False), (3.0, 1.5, True), (3.0, 1.0, True), (3.0, 0.5, True),
            (2.0, 1.0, True))


def clarabel():
    """The clarabel module, or one clear error naming the install command."""
    try:
        import clarabel as module
    except ImportError:
        raise InputError(
            "convex constraints (tolerance, region, direction, bounds, obstacles) need the "
            f"Clarabel solver: {INSTALL}") from None
    return module


@record
class Problem:
    """A convex Laplacian problem on one trajectory.

    ``a``/``b``: the Laplacian row coefficients (row ``i`` is
    ``p_i - a_i p_{i-1} - b_i p_{i+1}``, wrapped when ``closed``); ``rows``
    the rows kept in the objective.
    """

    reference: np.ndarray
    a: np.ndarray
    b: np.ndarray
    rows: np.ndarray
    closed: bool = False
    fixed: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.intp))
    fixed_targets: np.ndarray | None = None
    soft: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.intp))
    soft_targets: np.ndarray | None = None
    soft_penalties: np.ndarray | None = None
    balls: tuple = ()
    regions: tuple = ()
    directions: tuple = ()
    bounds: object = None


@record
class LeastSquares:
    """An objective ``||J u + r||^2 + sum diag u^2`` in the displacements ``u``.

    ``u = (P' - P).ravel()`` (sample-major, ``P`` the problem's reference);
    ``J`` a sparse ``(R, n d)`` matrix, ``r`` ``(R,)``, ``diag`` ``(n d,)``
    non-negative or None. ``scale`` is a characteristic displacement (for
    the solver's scaling; the constraints' own is used when larger). The
    objective is normalised by its value at ``u = 0``.
    """

    J: Any
    r: np.ndarray
    diag: np.ndarray | None = None
    scale: float = 0.0

    def value(self, move: np.ndarray) -> float:
        """The objective at the displacements ``move`` (n, d)."""
        u = np.asarray(move, dtype=float).ravel()
        res = self.J @ u + self.r
        value = float(res @ res)
        if self.diag is not None:
            value += float(self.diag @ (u * u))
        return value


@record
class Halfspaces:
    """Rows ``normals[k] . ((1 - t[k]) p[index[k]] + t[k] p[other[k]]) >= offsets[k]``.

    A row on one sample has ``t = 0``; on a segment, ``t`` places the point
    of the segment the row constrains.
    """

    index: np.ndarray
    normals: np.ndarray
    offsets: np.ndarray
    other: np.ndarray | None = None
    t: np.ndarray | None = None

    def points(self, P: np.ndarray) -> np.ndarray:
        """The constrained point of every row for the samples ``P``."""
        if self.other is None or self.t is None:
            return P[self.index]
        return (1 - self.t)[:, None] * P[self.index] + self.t[:, None] * P[self.other]


class LaplacianOperator:
    """The kept rows of the path or cycle Laplacian, applied with numpy (``L @ X``).

    Row ``i`` is ``x_i - a_i x_{i-1} - b_i x_{i+1}`` (wrapped when
    ``closed``; a missing neighbour at an open end has no term).
    ``toarray()`` gives the dense matrix (for small checks). No sparse
    matrices: the convex solves and their objectives need no scipy.sparse.
    """

    def __init__(self, a, b, rows, closed: bool):
        self.a, self.b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        self.rows = np.flatnonzero(rows)
        self.closed = closed
        self.shape = (len(self.rows), len(self.a))
        self.every_row = len(self.rows) == len(self.a)
        self._shaped: dict[int, tuple] = {}

    def __matmul__(self, x):
        x = np.asarray(x, dtype=float)
        coefficients = self._shaped.get(x.ndim)
        if coefficients is None:
            shape = (len(self.a),) + (1,) * (x.ndim - 1)
            coefficients = self._shaped[x.ndim] = (self.a.reshape(shape),
                                                   self.b.reshape(shape))
        a, b = coefficients
        if self.closed:
            out = x - a * np.roll(x, 1, axis=0) - b * np.roll(x, -1, axis=0)
        else:  # a missing neighbour has no term (the same sums, without its zero)
            out = x.copy()
            out[1:] -= a[1:] * x[:-1]
            out[:-1] -= b[:-1] * x[1:]
        return out if self.every_row else out[self.rows]

    def toarray(self) -> np.ndarray:
        return self @ np.eye(len(self.a))


def laplacian_operator(a, b, rows, closed: bool) -> LaplacianOperator:
    """The (kept rows of the) path or cycle Laplacian as a :class:`LaplacianOperator`."""
    return LaplacianOperator(a, b, rows, closed)


def _laplacian_sparse(a, b, rows, closed: bool):
    """The (kept rows of the) path or cycle Laplacian as a sparse CSR matrix."""
    import scipy.sparse as sp

    n = len(a)
    i = np.arange(n)
    prev, nxt = i - 1, i + 1
    if closed:
        prev, nxt = prev % n, nxt % n
        keep_p = keep_n = np.ones(n, dtype=bool)
    else:
        keep_p, keep_n = prev >= 0, nxt < n
    r = np.concatenate([i, i[keep_p], i[keep_n]])
    c = np.concatenate([i, prev[keep_p], nxt[keep_n]])
    v = np.concatenate([np.ones(n), -a[keep_p], -b[keep_n]])
    L = sp.csr_matrix((v, (r, c)), shape=(n, n))
    return L[np.flatnonzero(rows)]


def objective(problem: Problem, points: np.ndarray, operator=None) -> float:
    """The objective's value at ``points`` (unscaled).

    ``operator``: the problem's :func:`laplacian_operator`, when already built.
    """
    L = operator if operator is not None else laplacian_operator(
        problem.a, problem.b, problem.rows, problem.closed)
    move = points - problem.reference
    value = float(np.sum((L @ move) ** 2))
    if len(problem.soft) and problem.soft_penalties is not None:
        miss = points[problem.soft] - problem.soft_targets
        value += float(np.sum((problem.soft_penalties[:, None] * miss) ** 2))
    return value


def solve(problem: Problem, halfspaces: Halfspaces | None = None,
          least_squares: LeastSquares | None = None) -> tuple[np.ndarray, dict]:
    """The exact optimum and a few solver figures.

    The objective is the problem's Laplacian one, or ``least_squares`` when
    given (then the problem's ``a``, ``b``, ``rows`` and soft rows are unused).

    Solved by the banded interior-point method (:mod:`laptraj.solvers.banded_qp`);
    Clarabel (:func:`solve_clarabel`) only when that one does not converge, which
    is also how an infeasible set of constraints is proved so
    (:class:`ConstraintError`). ``info``: ``iterations``, ``status``,
    ``solver`` and ``halfspace_duals``, one multiplier per half-space row in
    the objective's own units (``grad objective = sum_k dual_k grad row_k``
    plus the other constraints' terms).
    """
    from laptraj.solvers import banded_qp, ipm

    try:
        points, info = banded_qp.solve(problem, halfspaces, least_squares)
        if info["status"] == "Solved":
            return points, info
        failed = f"{info['status']} after {info['iterations']} iterations"
    except ipm.BandedKKTError as exc:
        failed = str(exc)
    try:
        import clarabel  # noqa: F401
    except ImportError:
        raise ConstraintError(
            f"the convex solver stopped without an optimum ({failed}): the constraints "
            "probably cannot all be met at once; to decide it, install the Clarabel "
            f"solver: {INSTALL}") from None
    points, info = solve_clarabel(problem, halfspaces, least_squares)
    info["banded"] = failed
    return points, info


def solve_laplacian(problem: Problem, halfspaces: Halfspaces | None = None,
                    warm=None) -> tuple[np.ndarray, dict]:
    """:func:`solve` of the Laplacian objective, first by the exact active-set method.

    :mod:`laptraj.solvers.active_laplace` (the objective factored once per
    problem, ``warm`` the ``info["working"]`` of an earlier solve with
    other half-spaces); where it does not apply or gives up, :func:`solve`
    (the banded interior-point method, then Clarabel). ``info["solver"]``
    names the method that solved it.
    """
    from laptraj.solvers import active_laplace

    found = active_laplace.solve(problem, halfspaces, warm)
    if found is not None:
        return found
    points, info = solve(problem, halfspaces)
    info["working"] = None
    return points, info


def solve_clarabel(problem: Problem, halfspaces: Halfspaces | None = None,
                   least_squares: LeastSquares | None = None) -> tuple[np.ndarray, dict]:
    """The exact optimum (to Clarabel's tolerance) and a few solver figures.

    The interior-point method occasionally stalls short of its tolerance on
    nearly degenerate sets of half-spaces; the solve is then repeated with
    iterative refinement and then with other scalings of the residual
    unknowns (``SCALINGS``), and a result
    that met only Clarabel's reduced tolerances is used when no scaling
    reaches the full ones (the figures say so).
    """
    almost = None
    failed = ""
    for attempt, (norm_power, residual_power, refine) in enumerate(SCALINGS):
        points, info = _solve(problem, halfspaces, norm_power, residual_power, least_squares,
                              refine)
        info["attempts"] = attempt + 1
        if info["status"] == "Solved":
            return points, info
        if info["status"] == "AlmostSolved" and almost is None:
            almost = points, info
        failed = f"{info['status']} after {info['iterations']} iterations"
    if almost is not None:
        return almost
    raise SolverError(f"the convex solver stopped without an optimum ({failed}, with "
                      f"{len(SCALINGS)} scalings)")


def _objective_rows(problem, least_squares, scale, norm_power, residual_power):
    """The objective as residual rows ``M y + m0`` of the scaled unknowns ``y``.

    Returns ``(M, m0, c_r, w_r, qdiag, q)``: the solver minimises ``w_r
    ||rho||^2 + sum qdiag y^2 / 2 + q . y`` with ``rho = c_r (M y + m0)``.
    """
    import scipy.sparse as sp

    n, d = problem.reference.shape
    N = n * d
    g = g_norm(n)
    q = np.zeros(N)
    qdiag = np.zeros(N)
    if least_squares is not None:
        # Normalised by its value at y = 0, the residual rows as given.
        r = np.asarray(least_squares.r, dtype=float)
        norm = _ls_norm(least_squares)
        root = np.sqrt(norm)
        c_r = g ** (residual_power - 1.5)
        if least_squares.diag is not None:
            qdiag = 2.0 * np.asarray(least_squares.diag, dtype=float) * scale**2 / norm
        M = sp.csr_matrix(least_squares.J) * (scale / root)
        return M, r / root, c_r, 1.0 / c_r**2, qdiag, q
    c_r = g**residual_power
    L = _laplacian_sparse(problem.a, problem.b, problem.rows, problem.closed)
    LI = sp.kron(L, sp.identity(d), format="csr")
    w_r = g**norm_power / c_r**2
    if len(problem.soft):
        # (omega w)^2 ||P_c + s y_c - t_c||^2, scaled like the rest.
        w2 = np.repeat(problem.soft_penalties**2, d) * g**norm_power
        cols = (problem.soft[:, None] * d + np.arange(d)).ravel()
        qdiag[cols] = 2.0 * w2
        miss = (problem.reference[problem.soft] - problem.soft_targets).ravel() / scale
        q[cols] += 2.0 * w2 * miss
    return LI, np.zeros(LI.shape[0]), c_r, w_r, qdiag, q


def _sparse_rows(entries, m: int, N: int):
    """A CSR ``(m, N)`` matrix from a list of ``(rows, cols, values)`` triples."""
    import scipy.sparse as sp

    r, c, v = (np.concatenate(x) if x else np.zeros(0)
               for x in zip(*entries, strict=True))
    return sp.csr_matrix((v, (r.astype(np.intp), c.astype(np.intp))), shape=(m, N))


def _direction_rows(directions, P: np.ndarray):
    """Directions: ``B^T w = 0`` (d - 1 rows) and ``u . w >= 0``, ``w = p_{i+1} - p_i``.

    Returns the lists ``(zero_A, zero_b, nn_A, nn_b)`` (unreduced, unscaled).
    """
    n, d = P.shape
    N = n * d
    zero_A: list[Any] = []
    zero_b: list[Any] = []
    nn_A: list[Any] = []
    nn_b: list[Any] = []
    if not directions:
        return zero_A, zero_b, nn_A, nn_b
    zr: list[Any] = []
    nr: list[Any] = []
    zb: list[Any] = []
    nb: list[Any] = []
    for dr in directions:
        i = dr.index
        j = (i + 1) % n
        u = dr.unit
        basis = _complement(u)
        dp = P[j] - P[i]
        ci, cj = i * d + np.arange(d), j * d + np.arange(d)
        for m in range(basis.shape[1]):
            row = len(zb)
            zr.append((np.full(2 * d, row), np.concatenate([cj, ci]),
                       np.concatenate([basis[:, m], -basis[:, m]])))
            zb.append(-basis[:, m] @ dp)
        row = len(nb)
        nr.append((np.full(2 * d, row), np.concatenate([cj, ci]),
                   np.concatenate([-u, u])))
        nb.append(u @ dp)
    if zb:
        zero_A.append(_sparse_rows(zr, len(zb), N))
        zero_b.append(np.array(zb))
    nn_A.append(_sparse_rows(nr, len(nb), N))
    nn_b.append(np.array(nb))
    return zero_A, zero_b, nn_A, nn_b


def _box_rows(problem: Problem, P: np.ndarray):
    """Boxes: ``y <= (hi - P)/s``, ``-y <= (P - lo)/s``, for regions and the bounds."""
    import scipy.sparse as sp

    n, d = P.shape
    N = n * d
    nn_A: list[Any] = []
    nn_b: list[Any] = []
    boxes = [(np.array([r.index]), r.lo, r.hi) for r in problem.regions]
    bounds: Any = problem.bounds
    if bounds is not None:
        boxes.append((np.arange(n), bounds.lo, bounds.hi))
    for idx, lo, hi in boxes:
        cols = (idx[:, None] * d + np.arange(d)).ravel()
        m = len(cols)
        eye = sp.csr_matrix((np.ones(m), (np.arange(m), cols)), shape=(m, N))
        nn_A += [eye, -eye]
        nn_b += [(hi - P[idx]).ravel(), (P[idx] - lo).ravel()]
    return nn_A, nn_b


def _ball_rows(balls, P: np.ndarray) -> list:
    """Balls: ``(r/s, (P_i - c)/s + y_i)`` in the second-order cone, one block each."""
    import scipy.sparse as sp

    n, d = P.shape
    N = n * d
    soc = []
    for ball in balls:
        cols = ball.index * d + np.arange(d)
        soc.append(([sp.csr_matrix((-np.ones(d), (np.arange(1, d + 1), cols)),
                                   shape=(d + 1, N))],
                    [np.concatenate([[ball.radius], P[ball.index] - ball.center])]))
    return soc


class _Rows:
    """The constraint rows of one problem, built once and reused by every solve.

    Each right-hand side here is an unscaled vector (a solve divides it by
    its length scale ``s``), and the columns of the samples held exactly are
    already eliminated (their displacement ``y_fixed``, unscaled, moved to
    the right-hand side). ``zero``: the direction equalities; ``nn``: the
    direction signs, regions and bounds; ``soc``: one block per tolerance
    ball; each ``(A over the free unknowns (CSC), b)`` or None.
    """

    def __init__(self, problem: Problem):
        P = problem.reference
        zero_A, zero_b, nn_A, nn_b = _direction_rows(problem.directions, P)
        box_A, box_b = _box_rows(problem, P)
        nn_A += box_A
        nn_b += box_b
        soc = _ball_rows(problem.balls, P)
        self._eliminate(problem)
        self.zero = self._reduce(zero_A, zero_b)
        self.nn = self._reduce(nn_A, nn_b)
        self.soc = [self._reduce(A, bvec) for A, bvec in soc]
        self.laplacian: dict = {}

    def _eliminate(self, problem: Problem) -> None:
        """The samples held exactly: the free columns and the held displacement."""
        P = problem.reference
        n, d = P.shape
        N = n * d
        fixed_cols = (problem.fixed[:, None] * d + np.arange(d)).ravel()
        self.free = np.ones(N, dtype=bool)
        self.free[fixed_cols] = False
        self.y_fixed = np.zeros(N)
        if len(problem.fixed):
            self.y_fixed[fixed_cols] = (problem.fixed_targets - P[problem.fixed]).ravel()
        self.nfree = int(self.free.sum())
        self.column = np.full(N, -1, dtype=np.intp)
        self.column[self.free] = np.arange(self.nfree)

    def _reduce(self, A_list, b_list):
        import scipy.sparse as sp

        if not A_list:
            return None
        A = sp.vstack(A_list, format="csc")
        free = self.free
        return A[:, free], np.concatenate(b_list) - A[:, ~free] @ self.y_fixed[~free]

    def halfspaces(self, halfspaces: Halfspaces | None, P: np.ndarray, d: int):
        """The rows ``-n . y_pt <= n . P_pt - h`` over the free unknowns (b unscaled)."""
        import scipy.sparse as sp

        if halfspaces is None or not len(halfspaces.index):
            return None
        m = len(halfspaces.index)
        normals = halfspaces.normals
        cols = (halfspaces.index[:, None] * d + np.arange(d)).ravel()
        vals = -normals.ravel()
        if halfspaces.other is not None and halfspaces.t is not None:
            t = halfspaces.t[:, None]
            cols = np.concatenate([cols, (halfspaces.other[:, None] * d + np.arange(d)).ravel()])
            vals = np.concatenate([-(normals * (1 - t)).ravel(), -(normals * t).ravel()])
        rows = np.tile(np.repeat(np.arange(m), d), len(cols) // (m * d))
        bvec = np.einsum("ij,ij->i", normals, halfspaces.points(P)) - halfspaces.offsets
        mapped = self.column[cols]
        held = mapped < 0
        if held.any():
            # The held samples' part, -n . y_fixed, moves to the right-hand side.
            np.subtract.at(bvec, rows[held], vals[held] * self.y_fixed[cols[held]])
        keep = ~held
        A = sp.csc_matrix((vals[keep], (rows[keep], mapped[keep])), shape=(m, self.nfree))
        return A, bvec


def _rows(problem: Problem) -> _Rows:
    """The problem's :class:`_Rows`, built on its first solve.

    Kept on the problem object, which is not to be changed in place once
    solved (a copy made with ``dataclasses.replace`` builds its own).
    """
    rows = problem.__dict__.get("_rows")
    if rows is None:
        rows = problem.__dict__["_rows"] = _Rows(problem)
    return rows


def _pad(A, width: int):
    """The CSC matrix ``A`` with zero columns appended up to ``width``."""
    import scipy.sparse as sp

    A = A.tocsc()
    extra = width - A.shape[1]
    indptr = np.concatenate([A.indptr, np.full(extra, A.indptr[-1])])
    return sp.csc_matrix((A.data, A.indices, indptr), shape=(A.shape[0], width))


def _solve(problem, halfspaces, norm_power, residual_power, least_squares=None,
           refine=False):
    cl = clarabel()
    P = problem.reference
    n, d = P.shape
    scale = _length_scale(problem, halfspaces)
    if least_squares is not None:
        scale = max(scale, float(least_squares.scale))
    rows = _rows(problem)
    free, nfree = rows.free, rows.nfree
    head, head_b, Q, q = _objective_block(problem, rows, least_squares, scale, norm_power,
                                          residual_power)
    kappa = (g_norm(n) ** norm_power / scale**2 if least_squares is None
             else 1.0 / _ls_norm(least_squares))
    A_all, b_all, cones, first = _constraint_blocks(cl, rows, head, head_b, halfspaces, P)
    b_all = b_all / scale
    solution = _clarabel_solve(cl, Q, q / scale, A_all, b_all, cones, refine)
    status = str(solution.status)
    if "Infeasible" in status:
        raise ConstraintError("the constraints cannot all be met at once (the convex solver "
                              f"proved them infeasible: {status})")
    if status not in ("Solved", "AlmostSolved"):
        return None, {"status": status, "iterations": int(solution.iterations)}
    y = rows.y_fixed / scale
    y[free] = np.asarray(solution.x)[:nfree]
    points = P + scale * y.reshape(n, d)
    if len(problem.fixed):
        points[problem.fixed] = problem.fixed_targets
    m = 0 if halfspaces is None else len(halfspaces.index)
    # Clarabel's objective is kappa times the problem's (see _objective_rows):
    # its multipliers in the unknowns y = (P' - P) / s are kappa s times ours.
    duals = np.maximum(np.asarray(solution.z)[first:first + m], 0.0) / (kappa * scale)
    info = {"iterations": int(solution.iterations), "status": status,
            "rows": int(A_all.shape[0]), "unknowns": nfree, "solver": "clarabel",
            "halfspace_duals": duals}
    return points, info


def g_norm(n: int) -> float:
    """The number of samples as the objective's normalisation uses it."""
    return float(max(n, 2))


def _ls_norm(least_squares: LeastSquares) -> float:
    """A least-squares objective's normalisation: its value at zero displacement."""
    r = np.asarray(least_squares.r, dtype=float)
    return max(float(r @ r), 1e-300)


def _objective_block(problem, rows, least_squares, scale, norm_power, residual_power):
    """The objective's equality rows and quadratic terms ``(head, head_b, Q, q)``.

    Objective: ``||M y + m0||^2`` (``||L (s y)||^2`` for the Laplacian) with
    residual unknowns ``rho = c (M y + m0)`` (one per row): minimise
    ``||rho||^2`` subject to ``rho - c M y = c m0``. This keeps the solver's
    KKT systems as well conditioned as ``M`` itself, not ``M^T M`` (for the
    Laplacian ``L^T L``, whose condition number grows like n^4). Laplacian:
    everything but the right-hand sides is independent of the scale, so it is
    built once (kept on ``rows``).
    """
    import scipy.sparse as sp

    free = rows.free
    key = (norm_power, residual_power)
    if least_squares is None and key in rows.laplacian:
        return rows.laplacian[key]
    LI, m0, c_r, w_r, qdiag, qv = _objective_rows(problem, least_squares, 1.0, norm_power,
                                                  residual_power)
    R = LI.shape[0]
    Q = sp.triu(sp.diags(np.concatenate([qdiag[free], np.full(R, 2.0 * w_r)])),
                format="csc")
    q = np.concatenate([qv[free], np.zeros(R)])
    head = sp.hstack([-c_r * LI[:, free], sp.identity(R)], format="csc")
    head_b = c_r * (LI[:, ~free] @ rows.y_fixed[~free])
    if least_squares is None:
        rows.laplacian[key] = head, head_b, Q, q
    else:
        # Scaled by this solve's scale (the residual rows are not
        # divided by it): undone by the division of the right-hand sides.
        head = sp.hstack([-c_r * LI[:, free] * scale, sp.identity(R)], format="csc")
        Q = sp.triu(sp.diags(np.concatenate([qdiag[free] * scale**2,
                                             np.full(R, 2.0 * w_r)])), format="csc")
        head_b = c_r * scale * (LI[:, ~free] @ rows.y_fixed[~free] + m0)
    return head, head_b, Q, q


def _constraint_blocks(cl, rows, head, head_b, halfspaces, P):
    """Every row in Clarabel's cone order: ``(A, b unscaled, cones, first half-space row)``.

    The objective's equalities and the direction equalities (zero cone),
    then the direction signs, boxes and half-spaces (non-negative cone),
    then one second-order cone per tolerance ball.
    """
    import scipy.sparse as sp

    d = P.shape[1]
    width = head.shape[1]
    blocks = [(head, head_b)]
    cones = []
    zero_rows = head.shape[0]
    if rows.zero is not None:
        blocks.append(rows.zero)
        zero_rows += rows.zero[0].shape[0]
    cones.append(cl.ZeroConeT(zero_rows))
    nn = [blk for blk in (rows.nn, rows.halfspaces(halfspaces, P, d)) if blk is not None]
    # The half-spaces' first row: after the equalities and the other sign rows.
    first = zero_rows + (rows.nn[0].shape[0] if rows.nn is not None else 0)
    if nn:
        blocks += nn
        cones.append(cl.NonnegativeConeT(sum(A.shape[0] for A, _ in nn)))
    blocks += rows.soc
    cones += [cl.SecondOrderConeT(A.shape[0]) for A, _ in rows.soc]
    A_all = sp.vstack([_pad(A, width) for A, _ in blocks], format="csc")
    b_all = np.concatenate([bvec for _, bvec in blocks])
    return A_all, b_all, cones, first


def _clarabel_solve(cl, Q, q, A, b, cones, refine: bool):
    """One Clarabel solve at the project's tolerances; its solution object."""
    settings = cl.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = TOLERANCE
    settings.tol_feas = settings.tol_ktratio = TOLERANCE
    settings.max_iter = 200
    settings.iterative_refinement_enable = refine
    solver = cl.DefaultSolver(Q, q, A, b, cones, settings)
    return solver.solve()


def _complement(u: np.ndarray) -> np.ndarray:
    """An orthonormal basis ``(d, d-1)`` of the directions perpendicular to ``u``."""
    d = len(u)
    if d == 1:
        return np.zeros((1, 0))
    q, _ = np.linalg.qr(np.column_stack([u, np.eye(d)]))
    return q[:, 1:d]


def _length_scale(problem: Problem, halfspaces: Halfspaces | None) -> float:
    """A characteristic displacement: how far the constraints move samples."""
    P = problem.reference
    extent = float(np.max(np.ptp(P, axis=0))) if len(P) > 1 else 1.0
    sizes = [1e-6 * max(extent, 1e-300)]
    if len(problem.fixed):
        sizes.append(float(np.abs(problem.fixed_targets - P[problem.fixed]).max()))
    if len(problem.soft):
        sizes.append(float(np.abs(problem.soft_targets - P[problem.soft]).max()))
    for ball in problem.balls:
        sizes.append(float(np.abs(ball.center - P[ball.index]).max()))
    for r in problem.regions:
        sizes.append(float(np.maximum(np.maximum(r.lo - P[r.index], P[r.index] - r.hi), 0).max()))
    if halfspaces is not None and len(halfspaces.index):
        gap = halfspaces.offsets - np.einsum("ij,ij->i", halfspaces.normals,
                                             halfspaces.points(P))
        sizes.append(float(np.max(gap, initial=0.0)))
    return max(sizes)
