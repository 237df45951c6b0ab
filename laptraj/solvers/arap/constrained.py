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
- otherwise as a small sparse convex QP through Clarabel
  (:func:`laptraj.solvers.qp.solve` with a :class:`~laptraj.solvers.qp.LeastSquares`
  objective): tolerance balls are second-order cones, regions and bounds
  boxes, directions exact rows, held samples eliminated, and every obstacle
  is linearised into half-spaces at ``x``, per sample and per segment near
  it (:func:`laptraj.solvers.obstacles.linearise`), again at every
  iteration. When the QP's step is not clear of an obstacle (the
  linearisation's second-order error), the obstacles are linearised again
  at that step, those half-spaces added to the earlier ones (each bounds
  another point of a segment, so together they cover a segment that slides
  along an obstacle), and the QP re-solved, at most ``RELINEARISE`` times.

A step is accepted only if the true cost of eq 21 falls and the result
meets every constraint (:func:`laptraj.constraints.check.worst`, a tenth
of the slack the final check allows), so the result is never worse than
the start and always feasible. The damping follows :mod:`.lm` (Nielsen's
update, Moré's scaling), and so do the convergence tests: the cost at its
rounding floor, an accepted step lowering it by at most ``tolerance``
(relative; for a QP step at least ``QP_TOLERANCE``, the interior-point
method's noise), a stall, or no step lowering the cost beyond rounding. At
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
from laptraj.solvers.arap.normal import (
    _MAX_DAMPING,
    _damped_step,
    _NormalEquations,
)
from laptraj.solvers.arap.objective import _reference_terms, _Report

#: Relative cost decrease that counts as converged for a QP step (the
#: interior-point method's steps carry noise of about 1e-10 of their scale).
QP_TOLERANCE = 1e-9

#: Re-linearisations of the obstacles at a step that is not clear.
RELINEARISE = 3

#: Fraction of the final check's slack that an accepted iterate may use.
ACCEPT_SLACK = 0.1

#: Kinds solved here (``closed`` is not).
KINDS = frozenset({"ball", "region", "direction", "bounds", "obstacle"})


@dataclasses.dataclass
class _ConstrainedReport(_Report):
    """A constrained descent: :class:`_Report` plus the QP solves it made."""

    qp_solves: int = 0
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


class _Stepper:
    """The constrained QP step of the damped model at one iterate."""

    def __init__(self, system, fixed: np.ndarray, clearance: float):
        from laptraj.solvers import qp

        self.qp = qp
        self.system = system
        self.fixed = fixed
        self.clearance = clearance
        self.active = [np.zeros(0, np.intp) for _ in system.obstacles]

    def _problem(self, points):
        qp, system = self.qp, self.system
        n = len(points)
        return qp.Problem(points, np.zeros(n), np.zeros(n), np.ones(n, dtype=bool),
                          fixed=self.fixed, fixed_targets=points[self.fixed],
                          balls=system.balls, regions=system.regions,
                          directions=system.directions, bounds=system.bounds)

    def _halfspaces(self, at, last_step):
        from laptraj.solvers.obstacles import _size, linearise, segment_distances

        obstacles = self.system.obstacles
        if not obstacles:
            return None
        for k, ob in enumerate(obstacles):
            dist = segment_distances(at, ob, self.system.closed)[0]
            margin = self.clearance + max(_size(ob), 4.0 * last_step)
            self.active[k] = np.union1d(self.active[k], np.flatnonzero(dist < margin))
        return linearise(at, obstacles, self.clearance, self.active, self.system.closed)

    def step(self, points, least_squares, last_step):
        """A feasible trial point and the number of QP solves; None when none was found."""
        from laptraj.errors import ConstraintError, SolverError
        from laptraj.solvers.constrained import polish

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
            trial = polish(self.system, trial, self.fixed)
            trial[self.fixed] = points[self.fixed]
            if meets(self.system, trial):
                return trial, solves
            if not self.system.obstacles:
                return None, solves
            at = trial
        return None, solves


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
    stepper = _Stepper(system, fixed, system.clearance + margin)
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
        step, predicted = _damped_step(lm.band, lm.grad, lm.damping, normal.u, normal.work)
        trial, predicted, qp_step = lm.feasible_trial(step, predicted, report)
        if trial is None:
            lm.damping.rejected()
            if lm.damping.value > _MAX_DAMPING:
                report.converged = True
                report.stop = "no feasible step lowers the cost beyond rounding"
                break
            continue
        if _stopped(report, lm.try_step(trial, predicted, qp_step, tolerance, report)):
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

    def feasible_trial(self, step, predicted, report):
        """The model step if it meets the constraints, else the QP's; ``(trial or None,
        predicted decrease, whether the QP made it)``."""
        n, d = self.points.shape
        points, damping = self.points, self.damping
        trial = None
        qp_step = False
        if step is not None:
            trial = points + step.reshape(n, d)
            if not meets(self.system, trial):
                trial = None
        if trial is None:
            # The unconstrained model step leaves the constraints: the QP.
            cone = self.cone
            J, r = _jacobian(self.lin, cone, self.curvature if cone is not None else None)
            extent = self.extent
            scale = extent * 1e-6 if step is None else float(np.abs(step).max())
            ls = self.stepper.qp.LeastSquares(J, r, damping.value * damping.weights,
                                              scale=max(scale, 1e-12 * extent))
            trial, solves = self.stepper.step(points, ls, self.last_step)
            report.qp_solves += solves
            qp_step = True
            if trial is not None:
                move = trial - points
                predicted = self.cost - ls.value(move) + float(
                    (damping.value * damping.weights) @ (move.ravel() ** 2))
        return trial, predicted, qp_step

    def try_step(self, trial, predicted, qp_step, tolerance, report):
        """Take ``trial`` if it lowers the true cost; why the descent stops, or None."""
        move = trial - self.points
        parts = _cost_parts(_columns(trial), self.terms, self.sqrt_mu)[:3]
        shown: Any = None
        if self.cone is not None:
            x, y = self.lin.x, self.lin.y
            angle_rows = np.stack((-x[:1], x[:1] - y[:1], y[:1]), axis=1)
            shown = _cone_curvature(self.cone, self.terms, angle_rows, _columns(move))
        if parts[0] < self.cost:
            return self._accept(trial, move, parts, predicted, qp_step, shown, tolerance,
                                report)
        return self._reject(predicted, qp_step, shown)

    def _accept(self, trial, move, parts, predicted, qp_step, shown, tolerance, report):
        trial_cost, trial_fixed, trial_edges = parts
        decrease = self.cost - trial_cost
        self.damping.accepted(decrease / predicted if predicted > 0 else 0.0)
        self.points, self.cost, self.fixed_part, self.edges = (trial, trial_cost, trial_fixed,
                                                               trial_edges)
        report.constrained_steps += qp_step
        self.last_step = float(np.abs(move).max())
        self.fresh = True
        if self.cone_on:
            self.curvature = np.maximum(shown, _CONE_DECAY * self.curvature)
        variable = self.cost - self.fixed_part
        if variable <= 100.0 * self.floor:
            self.floor = float(np.sum(np.add(*_rounding(self.edges, self.terms, self.sqrt_mu,
                                                        self.magnitude))))
        enough = max(tolerance, QP_TOLERANCE) if qp_step else tolerance
        self.slow, _, stop = _accepted_stop(decrease, variable, self.floor, self.last_decrease,
                                            self.slow, enough)
        self.last_decrease = decrease
        return stop

    def _reject(self, predicted, qp_step, shown):
        self.floor, noise = _cost_noise(self.edges, self.terms, self.sqrt_mu, self.magnitude,
                                        self.lin.r, self.cost)
        if qp_step:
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
