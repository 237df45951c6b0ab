"""Laplacian editing under the whole constraint system.

Convex kinds (tolerance balls, regions, bounds, directions) give the exact
optimum of the Laplacian objective through :mod:`laptraj.solvers.qp` (a
banded interior-point method, Clarabel as its fallback);
obstacles add sequential convex programming (:mod:`laptraj.solvers.obstacles`).
``closed`` uses the cycle Laplacian; a loop with position constraints only
(exact or soft) is solved directly and exactly by
:mod:`laptraj.solvers.cyclic_banded`. A reference that already meets every
constraint is the optimum (objective 0) and is returned unchanged.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from laptraj.constraints.check import worst
from laptraj.errors import ConvergenceWarning, InputError, SolverError


def coefficients(points: np.ndarray, weights: str, closed: bool):
    """Laplacian row coefficients ``a`` (previous) and ``b`` (next); wrapped when closed."""
    from laptraj.solvers.laplace import MIN_SEGMENT_FRACTION, laplacian_coefficients

    if not closed:
        return laplacian_coefficients(points, weights)
    n = len(points)
    a = np.full(n, 0.5)
    if weights == "scale":
        lengths = np.linalg.norm(np.roll(points, -1, axis=0) - points, axis=1)  # i -> i+1
        total = lengths.sum()
        if total > 0:
            lengths = np.maximum(lengths, MIN_SEGMENT_FRACTION * total)
            prev = np.roll(lengths, 1)
            a = lengths / (prev + lengths)
    return a, 1.0 - a


def polish(system, points: np.ndarray, fixed: np.ndarray) -> np.ndarray:
    """Remove the interior-point method's last 1e-10 from the convex blocks.

    Directions are made exact by moving the next sample onto the ray (or the
    sample itself when the next one is held), then balls are pulled in and
    regions and bounds clipped: each a move of the order of the solver's
    tolerance.
    """
    out = points.copy()
    n = len(out)
    held = np.zeros(n, dtype=bool)
    held[fixed] = True
    for dr in system.directions:
        i, j = dr.index, (dr.index + 1) % n
        w = out[j] - out[i]
        along = max(float(w @ dr.unit), 0.0)
        if not held[j]:
            out[j] = out[i] + along * dr.unit
        elif not held[i]:
            out[i] = out[j] - along * dr.unit
    for ball in system.balls:
        if held[ball.index]:
            continue
        v = out[ball.index] - ball.center
        dist = float(np.linalg.norm(v))
        if dist > ball.radius:
            out[ball.index] = ball.center + v * (ball.radius / dist)
    for box in system.regions:
        if not held[box.index]:
            out[box.index] = np.clip(out[box.index], box.lo, box.hi)
    if system.bounds is not None:
        free = ~held
        out[free] = np.clip(out[free], system.bounds.lo, system.bounds.hi)
    return out


def laplace_constrained(reference, system, *, hard: bool = True, omega: float = 1.0,
                        weights: str = "uniform", ends: str = "keep"):
    """The edited trajectory under ``system`` and the solve's report figures."""
    from laptraj.solvers import qp

    reference = np.asarray(reference, dtype=float)
    if ends == "free" and system.closed:
        raise InputError("laplace: ends 'free' has no meaning on a closed path (closed: true)")
    fixed = system.indices if hard else np.zeros(0, np.intp)
    figures: dict = {"solver": "banded interior point", "closed": bool(system.closed),
                     "kinds": sorted(system.kinds)}
    meets = all(v.amount <= v.slack for v in worst(system, reference).values())
    if meets and np.array_equal(reference[system.indices], system.targets):
        figures.update(objective=0.0, qp_iterations=0, unchanged=True)
        return reference.copy(), figures
    a, b = coefficients(reference, weights, system.closed)
    if system.closed and not (system.balls or system.regions or system.directions
                              or system.bounds is not None or system.obstacles):
        return _closed_positions(reference, system, a, b, hard, omega, weights, figures)
    problem = _problem(reference, system, a, b, hard, omega, ends)
    if system.obstacles:
        points = _solve_obstacles(problem, system, figures)
    else:
        points, info = qp.solve_laplacian(problem)
        figures.update(qp_iterations=info["iterations"], qp_status=info["status"],
                       solver=info["solver"])
    points = polish(system, points, fixed)
    figures["objective"] = qp.objective(problem, points)
    if hard and len(fixed):
        points[fixed] = system.targets
    figures["largest_move"] = float(np.linalg.norm(points - reference, axis=1).max())
    return points, figures


def _problem(reference, system, a, b, hard: bool, omega: float, ends: str):
    """The convex problem: Laplacian rows, held or soft targets and the convex rows."""
    from laptraj.solvers import qp

    n = len(reference)
    fixed = system.indices if hard else np.zeros(0, np.intp)
    rows = np.ones(n, dtype=bool)
    if ends == "free" and n > 2:
        rows[0] = rows[-1] = False
    return qp.Problem(
        reference, a, b, rows, closed=system.closed,
        fixed=fixed, fixed_targets=system.targets if hard else None,
        soft=np.zeros(0, np.intp) if hard else system.indices,
        soft_targets=None if hard else system.targets,
        soft_penalties=None if hard else omega * system.weights,
        balls=system.balls, regions=system.regions, directions=system.directions,
        bounds=system.bounds)


def _solve_obstacles(problem, system, figures: dict):
    """The optimum clear of the obstacles (their figures added to ``figures``)."""
    import warnings

    from laptraj.solvers.obstacles import solve_with_obstacles

    margin = 1e-10 * max(system.clearance, 1e-300)
    convex = dataclasses.replace(system, obstacles=())

    def accept(trial):
        return all(v.amount <= 0 for v in worst(convex, trial).values())

    points, found = solve_with_obstacles(problem, system.obstacles,
                                         system.clearance + margin, closed=system.closed,
                                         accept=accept)
    figures.update(found)
    figures["solver"] = " + ".join(sorted(found["qp_solvers"]))
    if not found["scp_converged"]:
        # stacklevel 3: the caller of laplace_constrained.
        warnings.warn(
            f"laplace: the obstacle iteration stopped after {found['scp_iterations']} "
            f"iterations without meeting its convergence test (last relative change "
            f"{found['scp_objective_change']:.2g}); its best path clear of every obstacle "
            "is used", ConvergenceWarning,
            stacklevel=3)
    return points


def _closed_positions(reference, system, a, b, hard, omega, weights, figures):
    """A loop under position constraints only: a direct solve, no Clarabel."""
    from laptraj.solvers import qp
    from laptraj.solvers.cyclic_banded import CyclicReducedLaplace, loop_edges, loop_solver

    penalties = None if hard else omega * system.weights
    solver = loop_solver(a, b, loop_edges(reference, weights), system.indices, penalties)
    points = reference + solver.solve(system.targets - reference[system.indices])
    if hard:
        points[system.indices] = system.targets
    if not np.isfinite(points).all():
        raise SolverError("the loop's Laplacian solve produced non-finite values")
    problem = qp.Problem(reference, a, b, np.ones(len(reference), dtype=bool), closed=True,
                         soft=np.zeros(0, np.intp) if hard else system.indices,
                         soft_targets=None if hard else system.targets,
                         soft_penalties=penalties)
    reduced = isinstance(solver, CyclicReducedLaplace)
    figures.update(solver=f"cyclic {'reduced' if reduced else 'banded'} (direct)",
                   objective=qp.objective(problem, points),
                   largest_move=float(np.linalg.norm(points - reference, axis=1).max()))
    return points, figures
