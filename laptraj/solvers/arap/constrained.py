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
  not clear of an obstacle (the linearisation's second-order error: a
  segment slid along it), the segments short of the clearance are first
  pushed out along the obstacle's normal by what they lack
  (:meth:`_Stepper.pushed`, a move of the second order of the step, exact
  for convex obstacles); when that does not clear every constraint, the
  obstacles are linearised again at that step, those half-spaces added to
  the earlier ones (each bounds another point of a segment, so together
  they cover a segment that slides along an obstacle), and the QP solved
  again, at most ``RELINEARISE`` times. Should the active set give up
  (degenerate rows), the QP goes to :func:`laptraj.solvers.qp.solve` with
  a :class:`~laptraj.solvers.qp.LeastSquares` objective instead; at tiny
  damping, where the damped matrix is nearly singular along the
  similarity motions eq 21 does not see, the step is rejected and the
  damping grows instead. The working set of the last QP starts the next
  one (:class:`_WorkingSet`: the re-linearised QP of the same step, and
  the next step's, whose rows are matched by the samples they touch and
  their direction); Goldfarb and Idnani's method reaches the same optimum
  from it, mostly without a change.

A step is accepted only if the true cost of eq 21 falls and the result
meets every constraint (:func:`laptraj.constraints.check.worst`, a tenth
of the slack the final check allows), so the result is never worse than
the start and always feasible. The damping follows :mod:`.lm` (Nielsen's
update, Moré's scaling; after a rejected step that was not clear of the
obstacles, or that the active set gave up at tiny damping, the damping
stays above that value for a while instead of falling straight back to
it), and so do the convergence tests: the cost at its
rounding floor, an accepted step lowering it by at most ``tolerance``
(relative; for a step of the interior-point fallback at least
``QP_TOLERANCE``, that method's noise), a stall, or no step lowering the cost beyond rounding. At
a converged point the QP's step is zero, so its optimality conditions are
the KKT conditions of eq 21 under the (linearised) constraints: a first-
order point, checked in the tests by a finite-difference probe along
feasible directions.

The damped system is built as :mod:`.lm` builds it (2-D open paths straight
from the residuals, :func:`.planar._planar_system`), again only when the
points or the cone curvature changed, and factorized in lower band storage
(:func:`_factored_step`; :class:`_StepFactor` solves with that factor).

A loop (``closed: true``) is solved the same way on its own normal
equations (:mod:`.cyclic`: a term of eq 21 at every sample, the unknowns in
the interleaved order 0, n-1, 1, n-2, ... that makes the cyclic band an
ordinary one): the QP's rows stay in the samples' order, the closing
segment ``p_{n-1} - p_0`` linearised like any other, and
:class:`_CyclicStepFactor` permutes every product and solve with the
interleaved factor; the interior-point fallback gets the wrapped Jacobian
on the loop's samples (:func:`_unwrapping`), and the coarse level of a long
loop is a loop, its displacement interpolated by a periodic spline.

When the constraints are inactive at the unconstrained optimum, that
optimum is the answer: :func:`arap_constrained` runs the unconstrained
exact solver and keeps its result if it meets every constraint; first
when the start touches no constraint, after the constrained descent (and
only if that descent ended with no row held) when it does. Above
``MULTILEVEL_SIZE`` samples the constrained descent runs coarse to fine as
the unconstrained solver does (:func:`_descend_levels`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from laptraj._validate import unique_sorted
from laptraj.constraints.check import worst
from laptraj.solvers.active_set import Factor as _Factor
from laptraj.solvers.active_set import halfspace_rows as _halfspace_rows
from laptraj.solvers.active_set import solve as _active_set
from laptraj.solvers.active_set import step_rows as _step_rows
from laptraj.solvers.arap.cyclic import normal_equations
from laptraj.solvers.arap.geometry import _columns, _wrapped
from laptraj.solvers.arap.linearization import _bend_directions, _linearize
from laptraj.solvers.arap.lm import (
    _CONE_DECAY,
    _CONE_INITIAL,
    COARSENING,
    MULTILEVEL_SIZE,
    _accepted_stop,
    _cone,
    _cone_curvature,
    _cone_edge_blocks,
    _cost_noise,
    _cost_parts,
    _rounding,
    _start,
    _stopped,
)
from laptraj.solvers.arap.normal import _MAX_DAMPING
from laptraj.solvers.arap.objective import _reference_terms, _Report
from laptraj.solvers.arap.planar import _planar_system
from laptraj.solvers.lapack import blas as _blas
from laptraj.solvers.lapack import lapack as _lapack
from laptraj.solvers.obstacle_field import obstacle_size as _obstacle_size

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

#: The relative decrease that ends the coarse level of :func:`_descend_levels`
#: (at most the caller's tolerance ends the fine one): the coarse result only
#: starts the fine descent.
COARSE_TOLERANCE = 1e-4

#: The fraction of a step's model decrease that a push out of an obstacle must keep
#: (:meth:`_Stepper.active_step`).
PUSH_KEEPS = 0.5

#: Segments linearised at an iterate: those within the clearance plus this fraction of
#: the obstacle's size, or four times the last step when that is larger (the rule of
#: the laplace stage's obstacle loop, :data:`laptraj.solvers.obstacles.MARGIN`).
MARGIN = 0.25

#: A distance's rounding, relative to the path's extent, that :meth:`_Stepper._short_sample`
#: allows beyond the slack of an accepted step (the sample's and the segment's distance
#: are computed by different sums).
ROUNDING = 1e-12

#: Kinds solved here (``closed`` is not).
KINDS = frozenset({"ball", "region", "direction", "bounds", "obstacle"})


@dataclasses.dataclass
class _ConstrainedReport(_Report):
    """A constrained descent: :class:`_Report` plus the QP solves it made."""

    qp_solves: int = 0
    clarabel_solves: int = 0
    constrained_steps: int = 0
    #: The last step computed was the active set's with a row held (a constraint
    #: holds the descent where it ended).
    held: bool = False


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




def _unwrapping(n: int, d: int):
    """The sparse map ((n + 2) d, n d) from a loop's samples to the wrapped polyline's
    (:func:`.geometry._wrapped`: ``p_{n-1}, p_0, ..., p_{n-1}, p_0``), sample-major:
    ``J @ _unwrapping(n, d)`` is a wrapped Jacobian on the loop's own samples."""
    import scipy.sparse as sp

    wrapped = np.concatenate(([n - 1], np.arange(n), [0]))
    cols = (wrapped[:, None] * d + np.arange(d)).ravel()
    return sp.csr_matrix((np.ones(len(cols)), (np.arange(len(cols)), cols)),
                         shape=(len(cols), n * d))


class _StepFactor(_Factor):
    """:class:`~laptraj.solvers.active_set.Factor` of a factorization in lower band
    storage (:func:`_factored_step`); the band itself (for products) stays upper.

    A working row whose multiplier is clearly negative before the KKT
    refinement leaves the working set without that refinement
    (``rough_signs``): a warm start whose contact has slid on to the next
    segment drops its old row for the price of an unrefined solve. The
    signs that make a working set the optimum are still judged after
    refinement (:func:`~laptraj.solvers.active_set.held_exactly`). An
    unrefined solution is not tested for being at rounding already
    (``rounding_first``): at the damping of a constrained step its KKT
    residuals are not (the first correction moved the step by 1e-9 to 1 of
    its size on the constraints-arap benchmark), so the test only cost a
    product with ``|H|``. A correction below ``settle`` (1e-6) of the step
    ends the refinement without computing the residuals again (``settle``
    of :func:`~laptraj.solvers.active_set.refine`): on the constraints-arap
    benchmark every such correction was followed by residuals at rounding,
    so the next round only confirmed it (the same bits); where it would not
    be, the step is still within about 1e-7 of itself of the exact one.
    """

    rough_signs = True
    rounding_first = False
    settle = 1e-6

    def solve_many(self, rhs: np.ndarray) -> np.ndarray:
        z, info = _lapack().dpbtrs(self.factor, rhs, lower=1)
        if info != 0:
            raise np.linalg.LinAlgError("dpbtrs failed")
        return z


class _CyclicStepFactor(_Factor):
    """:class:`~laptraj.solvers.active_set.Factor` of a loop's damped system (``closed``).

    The band, its lower factor and the damping are in the interleaved order of
    :class:`.cyclic._CyclicNormalEquations`; the active set sees the samples'
    own order (its rows, the step ``u``, the gradient): every product and solve
    permutes its vectors into the interleaved order and back (``perm``: the
    sample-order place of each interleaved unknown; ``inv``: its inverse).
    """

    def __init__(self, factor, step, band, width, shift, grad, perm, inv):
        super().__init__(factor, step[inv], band, width, shift[inv], grad[inv])
        self.perm, self.inv = perm, inv
        # the products and solves of the interleaved system, as an open path's
        self.interleaved = _StepFactor(factor, step, band, width, shift, grad)

    def times(self, u: np.ndarray) -> np.ndarray:
        return self.interleaved.times(u[self.perm])[self.inv]

    def times_abs(self, u: np.ndarray) -> np.ndarray:
        return self.interleaved.times_abs(u[self.perm])[self.inv]

    def solve_many(self, rhs: np.ndarray) -> np.ndarray:
        return self.interleaved.solve_many(np.asfortranarray(rhs[self.perm]))[self.inv]


def _interleaving(normal):
    """``(perm, inv)`` of a loop's normal equations: the sample-major place of each
    interleaved unknown, and the interleaved place of each sample-major one."""
    k = normal.k
    c = np.arange(k)
    return ((normal.order[:, None] * k + c).ravel(), (normal.position[:, None] * k + c).ravel())


class _WorkingSet:
    """The last QP's working set, carried to the next iterate's rows (a warm start).

    Each row is known by the samples it touches and its direction: at the
    next iterate the row on the same samples pointing the most the same way
    (cosine above ``SAME_ROW``) stands for it, and a ball's row for the same
    ball. Only a start: :func:`_active_set` reaches the exact optimum from any
    working set (rows that do not belong leave it).
    """

    SAME_ROW = 0.9

    def __init__(self) -> None:
        self.keys = np.zeros(0, np.intp)
        self.vals = np.zeros((0, 0))
        self.balls: set[int] = set()

    @staticmethod
    def _keys(cols: np.ndarray, vals: np.ndarray, d: int) -> np.ndarray:
        """Each row's key: its first and last sample (of the rows ``cols``, ``vals``)."""
        samples = np.where(vals != 0, cols // d, -1)
        high = samples.max(axis=1)
        low = np.where(samples < 0, np.iinfo(np.intp).max, samples).min(axis=1)
        return low * (1 << 32) + high

    def keep(self, rows, work, balls, d: int) -> None:
        """Remember the rows ``work`` of ``rows`` (balls by their sample)."""
        special = {b.row for b in balls} | {c for b in balls for c in b.cuts}
        plain = np.array([k for k in work if k not in special], np.intp)
        self.keys = (self._keys(rows.cols[plain], rows.vals[plain], d) if len(plain)
                     else np.zeros(0, np.intp))
        self.vals = rows.vals[plain]
        self.balls = {b.index for b in balls if b.row in work}

    def among(self, rows, balls, d: int) -> list:
        """The remembered rows' places among ``rows`` (a new iterate's)."""
        found = [b.row for b in balls if b.index in self.balls]
        if not len(self.keys) or not len(rows.rhs):
            return found
        keys = self._keys(rows.cols, rows.vals, d)
        for key, vals in zip(self.keys, self.vals, strict=True):
            same = np.flatnonzero(keys == key)
            if not len(same):
                continue
            near = rows.vals[same]  # the norms of these rows only (np.linalg.norm's sums)
            cos = near @ vals / np.maximum(np.sqrt(np.add.reduce(near * near, axis=1))
                                           * np.linalg.norm(vals), 1e-300)
            best = int(np.argmax(cos))
            if cos[best] > self.SAME_ROW:
                found.append(int(same[best]))
        return sorted(set(found))


class _Stepper:
    """The constrained step of the damped model at one iterate (active set, or Clarabel)."""

    #: Point arrays whose segment geometry is kept (:meth:`_geometry`).
    KNOWN = 4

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
        self.extent = extent
        self.active = [np.zeros(0, np.intp) for _ in system.obstacles]
        self.warm = _WorkingSet()
        self.work: list = []
        self.known: list = []  # see _geometry
        obstacles = system.obstacles
        # each obstacle's size and the centre of its enclosing ball (see _lower_bounds)
        self.sizes = np.array([_obstacle_size(ob) for ob in obstacles], dtype=float)
        self.centres = np.array([ob.center if ob.shape == "sphere" else 0.5 * (ob.lo + ob.hi)
                                 for ob in obstacles], dtype=float).reshape(len(obstacles), d)

    def margin(self, k: int, step: float) -> float:
        """How near obstacle ``k`` a segment must come to be linearised, after a step
        of ``step`` (max norm): the clearance plus ``MARGIN`` of the obstacle's size or
        four times the step."""
        return self.clearance + max(MARGIN * float(self.sizes[k]), 4.0 * step)

    def meets(self, points, ahead: bool = True, step: float = 0.0) -> bool:
        """:func:`meets`, with exact segment distances only for segments that may be near.

        ``ahead``: ``points`` are likely the next iterate (a QP's step of
        ``step``, max norm): the segments :meth:`_halfspaces` would linearise
        there are measured in the same pass. Else (the unconstrained model
        step, which mostly misses an obstacle) only the segments that may be
        short, obstacle by obstacle until one is.
        """
        if not all(v.amount <= ACCEPT_SLACK * v.slack
                   for v in worst(self.convex, points).values()):
            return False
        from laptraj.constraints.check import RELATIVE

        clearance = self.system.clearance
        if not ahead and self._short_sample(points):
            return False
        if ahead:
            # the segments :meth:`_halfspaces` linearises at these points if they are
            # taken, measured in the same pass (one pass for every obstacle)
            self._measure(points, [_with(self._bounds(points, k) < self.margin(k, step),
                                         self.active[k])
                                   for k in range(len(self.sizes))])
        for k in range(len(self.sizes)):
            bounds = self._bounds(points, k)
            near = np.flatnonzero(bounds <= clearance)
            if not len(near):
                continue
            dist = self._segments(points, k, near)[0]
            slack = RELATIVE * max(clearance, float(self.sizes[k]))
            if clearance - float(dist.min()) > ACCEPT_SLACK * slack:
                return False
        return True

    def _short_sample(self, points) -> bool:
        """Whether some sample is short of the clearance by more than :meth:`meets`
        allows, beyond the rounding of computing it (``ROUNDING`` of the path's
        extent): then so is each segment that ends at it, and :meth:`meets` is False.

        Obstacle by obstacle until one is; the samples' own distances cost a few
        array operations, where a segment's cost a dozen (the unconstrained model
        step mostly presses a sample into an obstacle its contact held).
        """
        from laptraj.constraints.check import RELATIVE

        clearance = self.system.clearance
        for k, ob in enumerate(self.system.obstacles):
            allowed = (ACCEPT_SLACK * RELATIVE * max(clearance, float(self.sizes[k]))
                       + ROUNDING * self.extent)
            if clearance - float(ob.distance(points).min()) > allowed:
                return True
        return False

    def _derive(self, points, base, moved: np.ndarray) -> None:
        """The geometry of ``points``, which differ from ``base`` only at the samples
        ``moved``: what is known of ``base`` (:meth:`_geometry`), the segments that
        end at a moved sample made afresh (the same values as computed from scratch:
        every segment's are its own)."""
        known = self._geometry(base)
        if "chords" not in known:
            return
        n = len(points)
        closed = self.system.closed
        m = n if closed else n - 1
        changed = unique_sorted(np.concatenate([(moved - 1) % n, moved]))
        changed = changed[changed < m]
        mid, half = known["chords"]
        mid, half = mid.copy(), half.copy()
        if len(changed):
            p0, p1 = points[changed], points[(changed + 1) % n]
            e = p1 - p0
            mid[changed] = 0.5 * (p0 + p1)
            half[changed] = 0.5 * np.sqrt(np.einsum("ij,ij->i", e, e))
        out: dict = {"chords": (mid, half)}
        for k, ob in enumerate(self.system.obstacles):
            if ("bounds", k) in known:
                bounds = known["bounds", k].copy()
                if len(changed):
                    bounds[changed] = _lower_bounds((mid[changed], half[changed]), ob)
                out["bounds", k] = bounds
            if ("segments", k) in known:
                dist, nearest, t, done = (a.copy() for a in known["segments", k])
                done[changed] = False
                out["segments", k] = (dist, nearest, t, done)
        self.known = [(points, out), *[kv for kv in self.known if kv[0] is not points]
                      ][: self.KNOWN]

    def _geometry(self, points) -> dict:
        """What is known of the segments of ``points`` (one of the last ``KNOWN`` point
        arrays asked about, by identity: the iterate, its trials): per obstacle, the
        lower bounds and the exact distances computed so far."""
        for at, known in self.known:
            if at is points:
                return known
        self.known = [(points, {}), *self.known[: self.KNOWN - 1]]
        return self.known[0][1]

    def _bounds(self, points, k: int) -> np.ndarray:
        """:func:`_lower_bounds` of obstacle ``k``, once per points."""
        known = self._geometry(points)
        if ("bounds", k) not in known:
            if points.shape[1] > 3:
                if "chords" not in known:
                    known["chords"] = _chords(points, self.system.closed)
                known["bounds", k] = _lower_bounds(known["chords"], self.system.obstacles[k])
            else:
                if "rows" not in known:  # the midpoints' coordinates as rows (d, m)
                    if "chords" in known:
                        known["rows"] = np.ascontiguousarray(known["chords"][0].T)
                    else:
                        known["rows"], half = _chord_rows(points, self.system.closed)
                        known["chords"] = known["rows"].T, half
                # every obstacle's not yet known, in one pass (each its own values)
                missing = [j for j in range(len(self.sizes)) if ("bounds", j) not in known]
                found = _lower_bounds_all(known["rows"], known["chords"][1],
                                          self.centres[missing], self.sizes[missing])
                for j, bounds in zip(missing, found, strict=True):
                    known["bounds", j] = bounds
        return known["bounds", k]

    def _known_segments(self, points, k: int) -> tuple:
        """The per-segment arrays of obstacle ``k`` at ``points``: ``(dist, nearest, t, done)``."""
        known = self._geometry(points)
        if ("segments", k) not in known:
            m = len(known["bounds", k]) if ("bounds", k) in known else len(
                self._bounds(points, k))
            known["segments", k] = (np.zeros(m), np.zeros((m, points.shape[1])),
                                    np.zeros(m), np.zeros(m, dtype=bool))
        return known["segments", k]

    def _measure(self, points, wanted: list) -> None:
        """:meth:`_segments` of the segments ``wanted[k]`` of every obstacle ``k``, the
        missing ones of all obstacles in one :meth:`~laptraj.solvers.obstacle_field.Field.exact`
        pass (each pair's own closed form: the values :func:`_segment_subset` gives)."""
        from laptraj.solvers.obstacle_field import field_of

        n = len(points)
        parts = []
        for k, idx in enumerate(wanted):
            done = self._known_segments(points, k)[3]
            parts.append(idx[~done[idx]])
        count = [len(part) for part in parts]
        if not sum(count):
            return
        seg = np.concatenate(parts)
        ob = np.repeat(np.arange(len(parts)), count)
        found = field_of(self.system.obstacles).exact(points[seg], points[(seg + 1) % n], ob)
        start = 0
        for k, missing in enumerate(parts):
            if len(missing):
                dist, nearest, t, done = self._known_segments(points, k)
                end = start + len(missing)
                dist[missing], nearest[missing], t[missing] = (a[start:end] for a in found)
                done[missing] = True
                start = end

    def _segments(self, points, k: int, idx: np.ndarray):
        """:func:`_segment_subset` of obstacle ``k``, each segment once per points."""
        dist, nearest, t, done = self._known_segments(points, k)
        missing = idx[~done[idx]]
        if len(missing):
            found = _segment_subset(points, self.system.obstacles[k], missing,
                                    self.system.closed)
            dist[missing], nearest[missing], t[missing] = found
            done[missing] = True
        return dist[idx], nearest[idx], t[idx]

    def _halfspaces(self, at, last_step):
        """The obstacles linearised at ``at`` (segments near them, and all linearised before)."""
        from laptraj.solvers.obstacles import linearise

        obstacles = self.system.obstacles
        if not obstacles:
            return None
        segments = []
        known = self._geometry(at)
        margins = [self.margin(k, last_step) for k in range(len(obstacles))]
        wanted = [_with(self._bounds(at, k) < margin, self.active[k])
                  for k, margin in enumerate(margins)]
        self._measure(at, wanted)
        for k, (margin, near) in enumerate(zip(margins, wanted, strict=True)):
            dist = self._segments(at, k, near)[0]
            self.active[k] = unique_sorted(np.concatenate([self.active[k], near[dist < margin]]))
            # every active segment is among ``near``, measured: linearise reads only
            # those of the per-segment arrays
            segments.append(known["segments", k][:3])
        return linearise(at, obstacles, self.clearance, self.active, self.system.closed,
                         segments)

    def active_step(self, points, factor: _Factor, last_step, retry: bool = True,
                    decrease=None):
        """``(trial or None, QP solves, whether the active set decided)``.

        The exact minimiser of the damped model under every constraint
        (:func:`_active_set`), the obstacles linearised at ``points`` and,
        when the result is not clear of them, again at the result (rows
        added, at most ``RELINEARISE`` times), as :meth:`step` does. When a
        warm-started solve gives up, a cold one is tried only if ``retry``.
        A step short of the obstacles is pushed out (:meth:`pushed`) when
        that keeps at least ``PUSH_KEEPS`` of the model decrease
        (``decrease(trial)``) of the step; the push works against the
        multipliers of the obstacles' rows, and near a constrained optimum
        both are of the second order of the step.
        :attr:`work` is the last solve's working set.
        """
        n, d = points.shape
        rows, balls = _step_rows(self.system, points, self.held,
                                 self._halfspaces(points, last_step))
        work = self.warm.among(rows, balls, d)
        for solves in range(1, RELINEARISE + 2):
            found = _active_set(factor, rows, self.tol, work, balls)
            if found is None and len(work) and retry:  # the warm start gave up: from the step
                found = _active_set(factor, rows, self.tol, [], balls)
            if found is None:
                return None, solves, False
            u, work = found
            self.work = work
            self.warm.keep(rows, work, balls, d)
            trial = self._polished(points, points + u.reshape(n, d))
            if self.meets(trial, step=_largest_move(trial, points)):
                return trial, solves, True
            if not self.system.obstacles:
                return None, solves, True
            pushed = self.pushed(trial)
            if pushed is not None and self.meets(pushed, step=_largest_move(pushed, points)) and (
                    decrease is None or decrease(pushed) >= PUSH_KEEPS * decrease(trial)):
                return pushed, solves, True
            rows = rows.join(_halfspace_rows(self._halfspaces(trial, last_step), points,
                                             self.held).unique())
        return None, RELINEARISE + 1, True

    def pushed(self, trial):
        """``trial`` with every segment short of the clearance moved out of it, or None.

        Each such segment (both its samples) is translated along the normal
        of its distance at its nearest point, by what it lacks: for a convex
        obstacle every point of the segment then keeps the clearance (the
        segment lies on the far side of the obstacle's supporting plane
        there). A step of the QP slides a segment touching an obstacle
        along it and misses by the second order of the step; this repairs
        that without linearising again. None when a segment is inside an
        obstacle or has a held sample; the caller checks the result
        (:meth:`meets`: a pushed sample may take a neighbour's segment or
        another constraint out of its slack).
        """
        n, d = trial.shape
        out = trial.copy()
        held = np.zeros(n, dtype=bool)
        held[self.fixed] = True
        target = self.clearance
        moved = []
        for k, ob in enumerate(self.system.obstacles):
            near = np.flatnonzero(self._bounds(trial, k) <= target)
            dist, nearest, _ = self._segments(trial, k, near)
            short = dist < target
            if not np.any(short):
                continue
            idx, q, dist = near[short], nearest[short], dist[short]
            foot = ob.center if ob.shape == "sphere" else np.clip(q, ob.lo, ob.hi)
            normal = q - foot
            size = np.linalg.norm(normal, axis=1)
            ends = np.concatenate([idx, (idx + 1) % n])
            if np.any(dist <= 0) or np.any(size == 0) or np.any(held[ends]):
                return None
            push = ((target - dist) / size)[:, None] * normal
            np.add.at(out, ends, np.concatenate([push, push]))
            moved.append(ends)
        if moved:
            self._derive(out, trial, np.concatenate(moved))
        return out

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
                          directions=system.directions, bounds=system.bounds,
                          closed=system.closed)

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


def _largest_move(points: np.ndarray, base: np.ndarray) -> float:
    """The largest coordinate change from ``base`` to ``points`` (the max norm)."""
    return float(np.abs(points - base).max())


def _with(mask: np.ndarray, extra: np.ndarray) -> np.ndarray:
    """The places of ``mask`` (a fresh array: changed) and the indices ``extra`` together,
    sorted and distinct (``unique_sorted`` of both, without its sort)."""
    mask[extra] = True
    return np.flatnonzero(mask)


def _chords(points, closed: bool):
    """Every segment's midpoint and half length, ``(mid (m, d), half (m,))``."""
    p0, p1 = (points, np.roll(points, -1, axis=0)) if closed else (points[:-1], points[1:])
    e = p1 - p0
    return 0.5 * (p0 + p1), 0.5 * np.sqrt(np.einsum("ij,ij->i", e, e))


def _chord_rows(points, closed: bool):
    """:func:`_chords` with the midpoints' coordinates as rows ``(d, m)``, d <= 3: the same
    values bit for bit (the half lengths' squares summed as ``np.einsum`` sums them,
    :func:`~laptraj.solvers.obstacle_field._row_sums`)."""
    from laptraj.solvers.obstacle_field import _row_sums

    rows = np.ascontiguousarray(points.T)
    p0, p1 = (rows, np.roll(rows, -1, axis=1)) if closed else (rows[:, :-1], rows[:, 1:])
    e = p1 - p0
    np.multiply(e, e, out=e)
    return 0.5 * (p0 + p1), 0.5 * np.sqrt(_row_sums(e))


def _lower_bounds(chords, ob) -> np.ndarray:
    """A lower bound of every segment's distance to the obstacle (its enclosing ball's),
    from the segments' :func:`_chords`."""
    mid, half = chords
    centre = ob.center if ob.shape == "sphere" else 0.5 * (ob.lo + ob.hi)
    off = mid - centre
    return np.sqrt(np.einsum("ij,ij->i", off, off)) - half - _obstacle_size(ob)


def _lower_bounds_rows(mid_rows, half, ob) -> np.ndarray:
    """:func:`_lower_bounds` from the midpoints' coordinate rows (d, m), d <= 3: the same
    values bit for bit (see :func:`~laptraj.solvers.obstacle_field._bound_rows`)."""
    from laptraj.solvers.obstacle_field import _row_sums

    centre = ob.center if ob.shape == "sphere" else 0.5 * (ob.lo + ob.hi)
    off = mid_rows - np.asarray(centre, dtype=float)[:, None]
    np.multiply(off, off, out=off)
    return np.sqrt(_row_sums(off)) - half - _obstacle_size(ob)


def _lower_bounds_all(mid_rows, half, centres, sizes) -> np.ndarray:
    """:func:`_lower_bounds_rows` of the obstacles of ``centres`` (k, d) and ``sizes``
    (k,), d <= 3, as rows (k, m): the same values bit for bit (the same differences,
    squares and sums, :func:`~laptraj.solvers.obstacle_field._row_sums`' order)."""
    off = mid_rows[None, :, :] - centres[:, :, None]
    np.multiply(off, off, out=off)
    d = off.shape[1]
    if d == 3:
        sums = (off[:, 0] + off[:, 2]) + off[:, 1]
    else:
        sums = off[:, 0] + off[:, 1] if d == 2 else off[:, 0].copy()
    return np.sqrt(sums) - half - sizes[:, None]


def _segment_subset(points, ob, idx, closed: bool):
    """:func:`~laptraj.solvers.obstacles.segment_distances` of the segments ``idx`` only
    (``closed``: the last one wraps to the first sample)."""
    from laptraj.solvers.obstacles import _exact_segments

    n, d = points.shape
    if not len(idx):
        return np.zeros(0), np.zeros((0, d)), np.zeros(0)
    return _exact_segments(points[idx], points[(idx + 1) % n], ob)


def _factored_step(band, grad, damping, u: int, work: np.ndarray, lower=None):
    """:func:`.normal._damped_step` keeping the factorization: ``(step, predicted, factor)``.

    The same LAPACK calls as ``dpbsv`` (``dpbtrf``, ``dpbtrs``), so the same
    step; ``(None, 0, None)`` when the damped matrix is not positive definite.
    ``lower``: the same matrix in lower band storage (the system's
    :attr:`~.normal._NormalEquations.lower`), factorized instead, as
    :func:`.normal._damped_step` does (about half the cost of the upper form);
    the factor is then lower (:class:`_StepFactor` solves with it).
    """
    lapack = _lapack()

    np.copyto(work, band if lower is None else lower)
    work[u if lower is None else 0] += damping.value * damping.weights
    factor, info = lapack.dpbtrf(work, lower=int(lower is not None), overwrite_ab=1)
    if info != 0:
        return None, 0.0, None
    solution, info = lapack.dpbtrs(factor, -grad[:, None], lower=int(lower is not None))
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


def _descend(start, reference, system, free, sqrt_mu, max_iterations, tolerance,
             damping0=None):
    """Constrained Levenberg-Marquardt from a feasible ``start`` (n, d); ``(result, report)``.

    ``damping0``: the initial damping (default: the cold start's, as in :mod:`.lm`).
    """
    n, d = start.shape
    fixed = np.flatnonzero(~free)
    closed = system.closed
    terms = _reference_terms(_wrapped(reference, closed))
    normal = normal_equations(n, d, free, closed)
    margin = 1e-10 * max(system.clearance, 1e-300)
    extent = max(float(np.max(np.ptp(start, axis=0))), 1e-300)
    stepper = _Stepper(system, fixed, system.clearance + margin, n, d, extent)
    points = start.copy()  # (n, d)
    begin = _start(normal.columns(_columns(points)), terms, sqrt_mu, normal, damping0)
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
                                                 normal.work, normal.lower)
        trial, predicted, kind = lm.feasible_trial(step, predicted, factor, report)
        if trial is None:
            if step is None and lm.damping.value < ILL_CONDITIONED:
                # positive definite only in exact arithmetic (d >= 3: torsion is
                # free): a little more damping, not the floor of a rejected step
                lm.damping.value *= 4.0
            else:
                lm.damping.rejected()
            if lm.damping.value > _MAX_DAMPING:
                report.converged = True
                report.stop = "no feasible step lowers the cost beyond rounding"
                break
            continue
        if _stopped(report, lm.try_step(trial, predicted, kind, tolerance, report)):
            break
    report.cost, report.damping = lm.cost, lm.damping.value
    return lm.points, report


def _coarse_samples(system, free: np.ndarray) -> np.ndarray:
    """Every ``COARSENING``-th sample, the ends, the held ones and every sample a
    constraint names (a direction's next sample too), sorted."""
    n = len(free)
    keep = np.zeros(n, dtype=bool)
    keep[::COARSENING] = True
    keep[-1] = True
    keep[~free] = True
    keep[np.asarray(system.indices, np.intp)] = True
    for block in (*system.balls, *system.regions):
        keep[block.index] = True
    for dr in system.directions:
        keep[[dr.index, (dr.index + 1) % n]] = True
    return np.flatnonzero(keep)


def _coarse_system(system, coarse: np.ndarray, start: np.ndarray):
    """``system`` on the samples ``coarse`` of ``start`` (each named sample at its place
    among them), the clearance raised by the sagitta of the longest coarse segment on
    the smallest obstacle (so that the samples between stay clear once interpolated)."""
    place = {int(i): k for k, i in enumerate(coarse)}
    clearance = system.clearance
    if system.obstacles:
        kept = start[coarse]
        if system.closed:  # the closing segment too
            kept = np.concatenate([kept, kept[:1]])
        chord = float(np.max(np.linalg.norm(np.diff(kept, axis=0), axis=1)))
        size = min(_obstacle_size(ob) for ob in system.obstacles)
        clearance += chord * chord / (8.0 * max(size, chord))

    def moved(blocks):
        return tuple(dataclasses.replace(b, index=place[int(b.index)]) for b in blocks)

    indices = np.array([place[int(i)] for i in system.indices], np.intp)
    return dataclasses.replace(system, indices=indices, balls=moved(system.balls),
                               regions=moved(system.regions),
                               directions=moved(system.directions), clearance=clearance)


def _descend_levels(start, reference, system, free, sqrt_mu, max_iterations, tolerance):
    """:func:`_descend`, coarse to fine above ``MULTILEVEL_SIZE`` samples.

    As :func:`.lm._relaxed_multilevel`: the constrained problem on every
    ``COARSENING``-th sample (and every sample a constraint names), its
    displacement interpolated by a cubic spline in the sample index, starts
    the descent on the full problem, which then only fixes the
    well-conditioned detail (the smooth modes, condition ~ stretch^4, are
    what makes a full-resolution descent crawl). The coarse level stops at a
    relative decrease of ``COARSE_TOLERANCE`` (its optimum is not the fine
    one's: converging it further only moves the guess by less than the fine
    descent's first step). The guess is used only if
    it meets every constraint (:meth:`_Stepper.meets`, the slack of an
    accepted step) and costs less than ``start``; and if the descent from it
    ends above ``start``'s cost the descent runs from ``start`` instead.
    """
    n, d = start.shape
    coarse = _coarse_samples(system, free)
    if n <= MULTILEVEL_SIZE or 2 * len(coarse) > n:
        return _descend(start, reference, system, free, sqrt_mu, max_iterations, tolerance)
    from scipy.interpolate import CubicSpline

    coarse_result, coarse_report = _descend_levels(
        start[coarse], reference[coarse], _coarse_system(system, coarse, start),
        free[coarse], sqrt_mu, max_iterations, max(tolerance, COARSE_TOLERANCE))
    change = coarse_result - start[coarse]
    if system.closed:  # a loop's displacement by a periodic spline, as .lm's
        guess = start + CubicSpline(np.append(coarse, n), np.vstack((change, change[:1])),
                                    bc_type="periodic")(np.arange(n))
    else:
        guess = start + CubicSpline(coarse, change)(np.arange(n))
    guess[~free] = start[~free]
    terms = _reference_terms(_wrapped(reference, system.closed))

    def columns(points):
        return _columns(_wrapped(points, system.closed))

    start_cost = _cost_parts(columns(start), terms, sqrt_mu)[0]
    extent = max(float(np.max(np.ptp(start, axis=0))), 1e-300)
    margin = 1e-10 * max(system.clearance, 1e-300)
    stepper = _Stepper(system, np.flatnonzero(~free), system.clearance + margin, n, d, extent)
    if stepper.meets(guess) and _cost_parts(columns(guess), terms, sqrt_mu)[0] < start_cost:
        # near the coarse minimum: its damping, as .lm's warm starts continue with
        # the damping the last descent ended with (not below where the active set
        # stays reliable)
        result, report = _descend(guess, reference, system, free, sqrt_mu, max_iterations,
                                  tolerance, max(coarse_report.damping or 0.0, ILL_CONDITIONED))
        if report.cost <= start_cost:
            _add_counts(report, coarse_report)
            return result, report
        coarse_report = _add_counts(report, coarse_report)
    result, report = _descend(start, reference, system, free, sqrt_mu, max_iterations,
                              tolerance)
    return result, _add_counts(report, coarse_report)


def _add_counts(report, other):
    """``report`` with the iterations and QP solves of ``other`` added."""
    report.iterations += other.iterations
    report.qp_solves += other.qp_solves
    report.clarabel_solves += other.clarabel_solves
    report.constrained_steps += other.constrained_steps
    return report


class _ConstrainedDescent:
    """The state of one :func:`_descend` between iterations (``fresh``: linearize again)."""

    def __init__(self, points, begin, terms, normal, stepper, sqrt_mu):
        n, d = points.shape
        (self.cost, self.fixed_part, self.edges, self.residuals, self.magnitude, self.floor,
         self.damping) = begin
        self.points, self.terms, self.normal, self.sqrt_mu = points, terms, normal, sqrt_mu
        self.stepper, self.system = stepper, stepper.system
        self.cone_on = d > 2
        # 2-D open paths: the system straight from the residuals (as :mod:`.lm`)
        self.planar = d == 2 and normal.k == 2 and normal.open_path
        self.curvature = np.full(len(terms.phi), _CONE_INITIAL)
        # a loop (closed): its band in the interleaved order, the step mapped back
        self.closed = not normal.open_path
        self.interleaving: Any = _interleaving(normal) if self.closed else None
        self.fresh = True
        self.stale = True  # the damped system's band no longer that of the points and curvature
        self.slow = 0
        self.last_decrease = math.inf
        self.last_step = 0.0
        self.conditioned = 0.0  # a floor of the damping, see feasible_trial
        self.sliding = 0.0  # another, see feasible_trial
        self.relinearised = False  # the last active-set step's obstacles linearised again
        self.extent = max(float(np.max(np.ptp(points, axis=0))), 1e-300)
        self.lin: Any = None  # the linearization (on demand in 2-D: see linearization)
        self.r: Any = None  # the residuals at the points
        self.cone: Any = None
        self.band: Any = None
        self.grad: Any = None

    def build(self) -> None:
        """The damped system at the current points (the cone curvature as it stands);
        assembled again only when either changed (not after a step that was not taken
        for another reason: the damping is added when the system is factorized)."""
        if self.fresh and self.planar:
            self.r, self.band, self.grad, diag = _planar_system(
                self.edges, self.terms, self.sqrt_mu, False, self.normal, self.residuals)
            self.lin, self.fresh, self.stale = None, False, False
            self.damping.rescale(diag)
            return
        if self.fresh:
            turning = bend = None
            if self.cone_on and self.residuals is not None:
                # the turning and the bend directions the linearization and the cone
                # both read, made once (the same values)
                turning = self.residuals[2][:3]
                bend = _bend_directions(self.edges.units[:, :-1], turning[1], turning[2],
                                        self.terms)
            self.lin = _linearize(self.edges, self.terms, self.sqrt_mu,
                                  residuals=self.residuals, bend=bend)
            self.r = self.lin.r
            self.cone = _cone(self.edges, self.terms, turning, bend) if self.cone_on else None
            self.fresh, self.stale = False, True
        if not self.stale:
            return
        self.stale = False
        lin, cone = self.lin, self.cone
        # the cone curvature on the edges, summed with the Gauss-Newton blocks before
        # they are written into the band (not added to the band block by block)
        edge = _cone_edge_blocks(cone, self.curvature) if cone is not None else None
        self.band, self.grad, diag = self.normal.assemble_edges(lin.x, lin.y, lin.r, None,
                                                                edge)
        self.damping.rescale(diag)

    def linearization(self):
        """The residuals' linearization at the points (2-D: made when first asked for)."""
        if self.lin is None:
            self.lin = _linearize(self.edges, self.terms, self.sqrt_mu,
                                  residuals=self.residuals)
        return self.lin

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
        if self.closed:
            perm, inv = self.interleaving
            trial = points + step[inv].reshape(n, d)
        else:
            trial = points + step.reshape(n, d)
        if self.stepper.meets(trial, ahead=False):
            report.held = False
            return trial, predicted, "model"
        model: _Factor
        if self.closed:
            model = _CyclicStepFactor(factor, step, self.band, self.normal.u,
                                      self.damping.value * self.damping.weights, self.grad,
                                      perm, inv)
        else:
            model = _StepFactor(factor, step, self.band, self.normal.u,
                                self.damping.value * self.damping.weights, self.grad)
        known: list = []

        def decrease(at):  # of the trial ``at``, each computed once (the push's test)
            for seen, value in known:
                if seen is at:
                    return value
            known.append((at, self._predicted(at - points)))
            return known[-1][1]

        # Below ILL_CONDITIONED a warm start that gives up is not retried cold: the
        # cold start gives up there too, at many times the cost, and either way
        # the step is rejected and the damping grows.
        trial, solves, decided = self.stepper.active_step(
            points, model, self.last_step, retry=self.damping.value >= ILL_CONDITIONED,
            decrease=decrease)
        report.qp_solves += solves
        if decided:
            report.held = bool(len(self.stepper.work))
            if trial is not None:
                predicted = decrease(trial)
            else:
                # Not clear of the obstacles after RELINEARISE rounds: the step
                # slides too far along them. Rejected, and the damping stays
                # above this value while the accepted steps still need the
                # obstacles linearised again (halved at each), rather than
                # falling back to it at once and failing again.
                self.sliding = max(self.sliding, 2.0 * self.damping.value)
            self.relinearised = solves > 1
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
        blas = _blas()

        u = move.ravel()
        if self.closed:
            u = u[self.interleaving[0]]
        Au = blas.dsbmv(self.normal.u, 1.0, self.band, u)
        return float(-2.0 * (self.grad @ u) - u @ Au)

    def _clarabel_trial(self, step, report):
        """The constrained model's minimiser through Clarabel; as :meth:`feasible_trial`."""
        points, damping = self.points, self.damping
        cone = self.cone
        J, r = _jacobian(self.linearization(), cone,
                         self.curvature if cone is not None else None)
        weights = damping.weights
        if self.closed:  # the wrapped samples' columns onto the loop's, sample order
            J = J @ _unwrapping(*points.shape)
            weights = weights[self.interleaving[1]]
        extent = self.extent
        scale = extent * 1e-6 if step is None else float(np.abs(step).max())
        ls = self.stepper.qp.LeastSquares(J, r, damping.value * weights,
                                          scale=max(scale, 1e-12 * extent))
        trial, solves = self.stepper.step(points, ls, self.last_step)
        report.qp_solves += solves
        report.clarabel_solves += solves
        predicted = 0.0
        if trial is not None:
            move = trial - points
            predicted = self.cost - ls.value(move) + float(
                (damping.value * weights) @ (move.ravel() ** 2))
        report.held = False
        return trial, predicted, "clarabel"

    def try_step(self, trial, predicted, kind, tolerance, report):
        """Take ``trial`` if it lowers the true cost; why the descent stops, or None."""
        move = trial - self.points
        columns = self.normal.columns
        parts = _cost_parts(columns(_columns(trial)), self.terms, self.sqrt_mu)
        shown: Any = None
        if self.cone is not None:
            x, y = self.lin.x, self.lin.y
            angle_rows = np.stack((-x[:1], x[:1] - y[:1], y[:1]), axis=1)
            shown = _cone_curvature(self.cone, self.terms, angle_rows,
                                    columns(_columns(move)))
        if parts[0] < self.cost:
            return self._accept(trial, move, parts, predicted, kind, shown, tolerance,
                                report)
        return self._reject(predicted, kind, shown)

    def _accept(self, trial, move, parts, predicted, kind, shown, tolerance, report):
        trial_cost, trial_fixed, trial_edges, self.residuals = parts
        decrease = self.cost - trial_cost
        self.damping.accepted(decrease / predicted if predicted > 0 else 0.0)
        self.damping.value = max(self.damping.value, self.conditioned, self.sliding)
        self.conditioned *= 0.5
        self.sliding *= 0.5 if kind == "active" and self.relinearised else 0.0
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
                                        self.r, self.cost)
        if kind == "clarabel":
            noise = max(noise, QP_TOLERANCE * self.cost)
        if predicted <= noise or self.damping.value > _MAX_DAMPING:
            return "no feasible step lowers the cost beyond rounding"
        if self.cone_on and np.any(shown > self.curvature):
            self.curvature = np.maximum(shown, self.curvature)
            self.stale = True
        self.damping.rejected()
        return None


def arap_constrained(start, reference, system, fixed, sqrt_mu, max_iterations, tolerance,
                     unconstrained):
    """Relaxed ARAP from a ``start`` meeting every constraint of ``system``.

    ``unconstrained(start)`` is the exact solver without the inequality
    constraints, ``(result, report)``; its result is kept when it meets
    every constraint (the constraints are then inactive at a local
    optimum). Otherwise the constrained descent's result is returned. When
    ``start`` already touches a constraint (:func:`_touches`: ``laplace``
    pressed it against one) the constrained descent runs first, and the
    unconstrained solve only if the descent ended with no constraint held
    (:attr:`_ConstrainedReport.held`); a descent that ended held by one is
    at a first-order point of the constrained problem and is the result.
    Returns ``(result, report)``; the result meets every constraint and its
    cost is never above the start's.
    """
    n = len(start)
    free = np.ones(n, dtype=bool)
    free[fixed] = False
    met, touching = _start_state(system, start)
    if not met or not touching:
        result, report = unconstrained(start)
        if meets(system, result):
            return result, report
        if not met:
            # Never expected after laplace; the final check names the constraint.
            return start.copy(), _ConstrainedReport(converged=True, stop="start outside the "
                                                    "constraints")
        constrained, again = _descend_levels(start, reference, system, free, sqrt_mu,
                                             max_iterations, tolerance)
        again.iterations += report.iterations
        return constrained, again
    constrained, again = _descend_levels(start, reference, system, free, sqrt_mu,
                                         max_iterations, tolerance)
    if again.held:
        return constrained, again
    result, report = unconstrained(start)
    if meets(system, result):
        report.iterations += again.iterations
        return result, report
    again.iterations += report.iterations
    return constrained, again


#: A constraint within this fraction of the path's extent of its limit is touched.
TOUCHING = 1e-6


def _touches(system, points) -> bool:
    """Whether some constraint of ``system`` is within ``TOUCHING`` of its limit at ``points``."""
    return _start_state(system, points)[1]


def _start_state(system, points) -> tuple[bool, bool]:
    """:func:`meets` and :func:`_touches` of ``points``, from one :func:`worst`."""
    from laptraj.constraints.check import RELATIVE
    from laptraj.solvers.obstacles import segment_distances

    extent = max(float(np.max(np.ptp(points, axis=0))), 1e-300)
    convex = dataclasses.replace(system, obstacles=(), kinds=None)
    # (amount, slack) of each kind; an obstacle's segments are measured exactly
    # only where they may touch it (every other distance is a lower bound above
    # that, so neither touching nor short: the same answer as worst())
    found = [(v.amount, v.slack) for v in worst(convex, points).values()]
    within = system.clearance + TOUCHING * extent
    for ob in system.obstacles:
        dist = (ob.distance(points) if len(points) == 1
                else segment_distances(points, ob, system.closed, within)[0])
        found.append((system.clearance - float(dist.min()),
                      RELATIVE * max(system.clearance, _obstacle_size(ob))))
    return (all(amount <= ACCEPT_SLACK * slack for amount, slack in found),
            any(amount >= -TOUCHING * extent for amount, _ in found))
