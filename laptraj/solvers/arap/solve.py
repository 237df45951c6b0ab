"""Relaxed and SVD ARAP on arrays: :func:`arap`, the public entry point.

Checks the input, holds the fixed samples, reduces trajectories that lie in
a lower-dimensional affine subspace (:func:`_subspace`), and runs the
chosen method: ``"relaxed"`` (:mod:`laptraj.solvers.arap.lm`),
``"relaxed-fast"`` (:mod:`laptraj.solvers.arap.fast`) or ``"svd"``
(:mod:`laptraj.solvers.arap.svd`). Eqs 17-21 of the seed paper; see the
package docstring (:mod:`laptraj.solvers.arap`).
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from typing import Any

import numpy as np

from laptraj._validate import check_fixed, check_scale
from laptraj.errors import ConstraintError, ConvergenceWarning, InputError, SolverError
from laptraj.solvers.arap.cyclic import normal_equations
from laptraj.solvers.arap.fast import _relaxed_fast
from laptraj.solvers.arap.geometry import _columns, _wrapped
from laptraj.solvers.arap.linearization import _linearize, _sample_gradients
from laptraj.solvers.arap.lm import _relaxed_exact
from laptraj.solvers.arap.objective import (
    _check_mu,
    _check_pair,
    _cost_and_edges,
    _reference_terms,
    _Report,
    arap_cost,
)
from laptraj.solvers.arap.svd import _svd_arap
from laptraj.solvers.blas_threads import one_blas_thread

METHODS = ("relaxed", "relaxed-fast", "svd")

#: relaxed: trajectories whose samples span fewer than d dimensions (singular
#: values of the centered samples at most this fraction of the largest) are
#: solved in their own affine subspace.
FLAT_TOLERANCE = 1e-12


def _subspace(points: np.ndarray, reference: np.ndarray):
    """The affine subspace holding both trajectories, if smaller than the space.

    Returns None, or ``(origin (d,), basis (d, r))`` with orthonormal
    columns and ``r < d``: singular values of the centered samples at most
    ``FLAT_TOLERANCE`` times the largest count as zero. Eq 21 only sees
    the trajectories' own geometry, so a planar (or straight) edit in R^d
    is solved in that plane (line), with the 2-D (1-D) solver; in the full
    space its planar optimum would be a saddle from which rounding can
    tip the descent out of the plane.
    """
    d = points.shape[1]
    if d == 1:
        return None
    both = np.vstack((points, reference))
    origin = both.mean(axis=0)
    _, singular, vt = np.linalg.svd(both - origin, full_matrices=False)
    rank = int(np.sum(singular > FLAT_TOLERANCE * singular[0])) if singular[0] > 0 else 0
    if rank >= d:
        return None
    return origin, np.ascontiguousarray(vt[: max(rank, 1)].T)


@dataclasses.dataclass(frozen=True)
class ArapReport:
    """What one :func:`arap` call did (``full_output=True``).

    Attributes
    ----------
    method : str
    iterations : int
        Linear solves (relaxed methods, accepted or not, summed over all
        descents) or local/global rounds (``"svd"``).
    cost_start, cost_end : float
        The eq-21 cost (with the call's ``mu``) of ``points`` and of the
        result, for every method (``"svd"`` minimises its own energy).
    converged : bool
        False when the iteration limit ended the descent.
    stop : str
        Why it stopped: ``"iteration limit"``, ``"relative decrease at most
        the tolerance"``, ``"cost at its rounding floor"``, ``"progress
        stalled"``, ``"no step lowers the cost beyond rounding"``, ``"no
        sample left to update"`` (``relaxed-fast``), ``"largest move below
        the step tolerance"`` (``svd``), ...
    gradient_norm : float or None
        Euclidean norm of the gradient of the eq-21 cost with respect to the
        free samples, at the result (``None`` for ``"svd"``, which does not
        minimise eq 21). The angle terms are not differentiable where a
        turning angle is 0 or pi in d >= 3; there a one-sided derivative is
        used.
    """

    method: str
    iterations: int
    cost_start: float
    cost_end: float
    converged: bool
    stop: str
    gradient_norm: float | None

    def figures(self) -> dict[str, Any]:
        """The report as plain data (the arap stage's report figures)."""
        return dataclasses.asdict(self)


def cost_gradient(points, reference, free, mu: float, closed: bool = False) -> np.ndarray:
    """Gradient of the eq-21 cost with respect to the samples, shape (n, d).

    Rows of samples that are not ``free`` (bool, shape (n,)) are 0.
    ``closed``: of the loop's cost (:func:`arap_cost` with ``closed``).
    """
    points, reference = _check_pair(points, reference)
    n, d = points.shape
    if n < 3:
        return np.zeros_like(points)
    sqrt_mu = math.sqrt(_check_mu(mu))
    terms = _reference_terms(_wrapped(reference, closed))
    _, edges = _cost_and_edges(_columns(_wrapped(points, closed)), terms, sqrt_mu)
    lin = _linearize(edges, terms, sqrt_mu)
    g, _ = _sample_gradients(lin)
    system = normal_equations(n, d, np.asarray(free, dtype=bool), closed)
    _, grad, _ = system.assemble(g, lin.r)
    return 2.0 * system.move(grad).T


def _solve(points, reference, fixed, free, method, mu, max_iterations, tolerance, closed):
    """The chosen method on checked input; ``(result, _Report)``."""
    n = len(points)
    if n < 3:
        result, report = points.copy(), _Report(converged=True, stop="fewer than 3 samples")
    elif method == "svd":
        result, report = _svd_arap(points, reference, fixed, max_iterations, tolerance)
    else:
        solver = _relaxed_exact if method == "relaxed" else _relaxed_fast
        loop = {"closed": True} if closed else {}  # not svd (checked by arap)
        flat = _subspace(points, reference)
        if flat is None:
            result, report = solver(points, reference, free, math.sqrt(mu), max_iterations,
                                    tolerance, **loop)
        else:
            origin, basis = flat
            reduced, report = solver((points - origin) @ basis, (reference - origin) @ basis,
                                     free, math.sqrt(mu), max_iterations, tolerance, **loop)
            result = origin + reduced @ basis.T
            result[fixed] = points[fixed]
            if (arap_cost(result, reference, mu, closed)
                    > arap_cost(points, reference, mu, closed)):
                result = points.copy()  # rounding of the change of basis, nothing gained
    return result, report


def _check_options(method, max_iterations, tolerance) -> tuple[int, float]:
    if method not in METHODS:
        raise InputError(f"`method` must be one of {', '.join(METHODS)}, got {method!r}")
    if isinstance(max_iterations, bool) or not isinstance(max_iterations, (int, np.integer)):
        raise InputError(f"`max_iterations` must be a whole number, got {max_iterations!r}")
    if max_iterations < 1:
        raise InputError(f"`max_iterations` must be at least 1, got {max_iterations!r}")
    if isinstance(tolerance, bool) or not isinstance(tolerance, (int, float, np.number)):
        raise InputError(f"`tolerance` must be a number, got {tolerance!r}")
    tolerance = float(tolerance)
    if not (math.isfinite(tolerance) and tolerance >= 0):
        raise InputError(f"`tolerance` must be a finite number >= 0, got {tolerance!r}")
    return int(max_iterations), tolerance


def arap(
    points,
    reference,
    fixed,
    *,
    method: str = "relaxed",
    mu: float = 0.1,
    max_iterations: int = 100,
    tolerance: float = 1e-10,
    full_output: bool = False,
    closed: bool = False,
) -> Any:
    """Restore the local shape of an edited trajectory (seed paper IV-C).

    Parameters
    ----------
    points : array-like, shape (n, d)
        The start, usually the Laplacian result (eq 14). Any d >= 1; in 1-D
        the angles (0 or pi) cannot change continuously and only the
        length-ratio terms act.
    reference : array-like, shape (n, d)
        The aligned reference whose angles (eq 17) and length ratios
        (eq 18) are to be kept.
    fixed : array-like of int, shape (k,)
        Samples held exactly where ``points`` has them (the constraints).
        ``method="svd"`` needs k >= 1.
    method : {"relaxed", "relaxed-fast", "svd"}
        ``"relaxed"``: minimize eq 21 to convergence (Levenberg-Marquardt,
        banded; a local minimum, see the module docstring). ``"relaxed-fast"``:
        the paper's approximation. ``"svd"``: classic SVD-based ARAP.
    mu : float
        Weight of the length-ratio terms in eq 21 (>= 0; the paper finds
        0.01 - 1 works). Unused by ``"svd"``.
    max_iterations : int
        Iteration limit per descent, >= 1 (``"relaxed"``, ``"relaxed-fast"``:
        linear solves, accepted or not; ``"svd"``: local/global rounds).
    tolerance : float
        Convergence: relative decrease of the cost (``"svd"``: of its ARAP
        energy) in one iteration, >= 0. Each method has its other tests as
        well: ``"relaxed"`` stops at the rounding floor of the cost (the
        usual end in d >= 3, where the minimum is mostly 0) and when
        progress stalls (:func:`_levenberg_marquardt`); ``"relaxed-fast"``
        when no sample is left to update; ``"svd"`` when a round moves no
        sample by more than ``SVD_STEP_TOLERANCE`` of the path length.
    full_output : bool
        Also return an :class:`ArapReport` (iterations, cost at start and
        end, converged, why it stopped, gradient norm).
    closed : bool
        The path is a loop (n >= 3): every sample has a term of eq 21, its
        neighbours taken cyclically, and the closing segment
        ``p_0 - p_{n-1}`` is kept like any other (:func:`arap_cost` with
        ``closed``). The relaxed methods only; ``"svd"`` refuses it.

    Returns
    -------
    ndarray, shape (n, d)
        The result. For the relaxed methods its eq-21 cost is never higher
        than that of ``points``; for ``"svd"`` its ARAP energy is never
        higher than after the first round.
    ArapReport
        Only with ``full_output=True``: ``(result, report)``.

    Raises
    ------
    InputError
        Bad shapes, non-finite values, unknown method, bad options, ``closed``
        with fewer than 3 samples or with ``"svd"``.
    ConstraintError
        A fixed index out of range, or no fixed sample for ``"svd"``.
    SolverError
        If the result is not finite.

    Warns
    -----
    ConvergenceWarning
        (a ``RuntimeWarning``) If ``max_iterations`` is reached before
        convergence; the best iterate so far is returned.
    """
    points, reference = _check_pair(points, reference)
    check_scale(reference, "edited by arap", "arap")
    check_scale(points, "edited by arap", "arap")
    mu = _check_mu(mu)
    max_iterations, tolerance = _check_options(method, max_iterations, tolerance)
    n = len(points)
    if closed:
        _check_closed(method, n)
    fixed = check_fixed(fixed, n)
    if method == "svd" and fixed.size == 0:
        raise ConstraintError("arap method 'svd' needs at least one fixed sample, got none")
    free = np.ones(n, dtype=bool)
    free[fixed] = False
    # Banded solves of bandwidth 3d - 1 and dot products: BLAS threads only
    # cost (laptraj.solvers.blas_threads).
    with one_blas_thread():
        result, report = _solve(points, reference, fixed, free, method, mu, max_iterations,
                                tolerance, closed)
    if not report.converged:
        warnings.warn(
            f"arap ({method}) did not converge in {max_iterations} iterations; "
            "returning the best iterate",
            ConvergenceWarning,
            stacklevel=2,
        )
    if not np.all(np.isfinite(result)):
        raise SolverError(f"arap ({method}) produced non-finite values")
    if not full_output:
        return result
    gradient = None if method == "svd" else float(
        np.linalg.norm(cost_gradient(result, reference, free, mu, closed)))
    return result, ArapReport(method, int(report.iterations),
                              arap_cost(points, reference, mu, closed),
                              arap_cost(result, reference, mu, closed), bool(report.converged),
                              report.stop, gradient)


def _check_closed(method: str, n: int) -> None:
    """A loop needs 3 samples and a relaxed method."""
    if n < 3:
        raise InputError(f"a closed path (closed: true) needs at least 3 samples, got {n}")
    if method == "svd":
        raise InputError(f"arap method {method!r} does not support closed paths (closed: true); "
                         "use method 'relaxed' (--arap relaxed, the default) or 'relaxed-fast'")


def arap_constrained(points, reference, fixed, system, *, mu: float = 0.1,
                     max_iterations: int = 100, tolerance: float = 1e-10):
    """Relaxed ARAP (method ``"relaxed"``) under the inequality constraints of ``system``.

    ``system`` is a :class:`laptraj.constraints.System`; its tolerance balls,
    regions, bounds, directions and obstacles are kept (see
    :mod:`laptraj.solvers.arap.constrained`); ``fixed`` samples are held where
    ``points`` has them, as in :func:`arap`. ``points`` must meet every
    constraint (the ``laplace`` stage's result does). Returns ``(result,
    ArapReport, figures)``: the result meets every constraint and its eq-21
    cost is never above that of ``points``; ``figures`` says whether the
    constraints were active at the result and how many QPs were solved.
    ``gradient_norm`` is the gradient's norm when the constraints are
    inactive and None otherwise (it need not vanish at a constrained
    optimum). A closed ``system`` (``closed: true``, n >= 3) is solved as a
    loop: the terms of eq 21 at every sample, the cyclic band of
    :mod:`laptraj.solvers.arap.cyclic`, the closing segment ``p_0 - p_{n-1}``
    kept clear of the obstacles like any other.

    Warns
    -----
    ConvergenceWarning
        If ``max_iterations`` is reached before convergence; the best
        iterate so far (which meets every constraint) is returned.
    """
    from laptraj.solvers.arap.constrained import arap_constrained as solve_constrained

    points, reference = _check_pair(points, reference)
    check_scale(reference, "edited by arap", "arap")
    check_scale(points, "edited by arap", "arap")
    mu = _check_mu(mu)
    max_iterations, tolerance = _check_options("relaxed", max_iterations, tolerance)
    n = len(points)
    closed = bool(system.closed)
    if closed:
        _check_closed("relaxed", n)
    fixed = check_fixed(fixed, n)
    free = np.ones(n, dtype=bool)
    free[fixed] = False

    def unconstrained(start):
        return _solve(start, reference, fixed, free, "relaxed", mu, max_iterations, tolerance,
                      closed)

    with one_blas_thread():
        if n < 3:
            result, report = unconstrained(points)
        else:
            result, report = solve_constrained(points, reference, system, fixed, math.sqrt(mu),
                                               max_iterations, tolerance, unconstrained)
    qp_solves = int(getattr(report, "qp_solves", 0))
    active = hasattr(report, "qp_solves")
    if not report.converged:
        warnings.warn(
            f"arap (relaxed) under {', '.join(sorted(system.kinds - {'position'}))} "
            f"constraints did not converge in {max_iterations} iterations; returning the "
            "best iterate (it meets every constraint)",
            ConvergenceWarning,
            stacklevel=2,
        )
    if not np.all(np.isfinite(result)):
        raise SolverError("arap (relaxed) produced non-finite values")
    gradient = None if active else float(
        np.linalg.norm(cost_gradient(result, reference, free, mu, closed)))
    # arap_cost of both, the reference's terms made once (the same values)
    start_cost = end_cost = 0.0
    if n >= 3:
        terms = _reference_terms(_wrapped(reference, closed))
        start_cost, end_cost = (_cost_and_edges(_columns(_wrapped(p, closed)), terms,
                                                math.sqrt(mu))[0] for p in (points, result))
    out = ArapReport("relaxed", int(report.iterations), start_cost, end_cost,
                     bool(report.converged), report.stop, gradient)
    return result, out, {"constraints_active": active, "qp_solves": qp_solves}
