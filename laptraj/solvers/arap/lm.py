"""The exact relaxed ARAP solver (method ``"relaxed"``): Levenberg-Marquardt on eq 21.

:func:`_levenberg_marquardt` is one damped (Gauss-)Newton descent, with the
cone curvature of eq 17 in d >= 3 (:func:`_cone_curvature`);
:func:`_relaxed_two_paths` descends twice in 2-D and keeps the better
local minimum; :func:`_relaxed_multilevel` solves long trajectories coarse
to fine; :func:`_relaxed_exact` chooses between them.

d >= 3: torsion and the cone of eq 17
-------------------------------------
Eq 21 sees turning angles and length ratios only, not torsion (rotation of
the rest of the curve about a segment), so in d >= 3 a curve can usually
keep every angle and ratio of the reference and still meet the constraints
by twisting: the minimum is 0, reached on a whole family of curves
(measured: scipy's least_squares and this solver both reach 1e-24 - 1e-28
on 3-D random walks, lifted LASA shapes and helices). Levenberg-Marquardt
ends on the member its damped steps lead to from the start (on lifted
LASA edits, within 7% of the extent of the start), and Gauss-Newton's
quadratic convergence on such zero-residual problems ends at the rounding
floor of the cost. J^T J is rank-deficient there (torsion is free), which
the damping handles. What it does not handle is the cone of the unsigned
angle: ``phi = |v|`` for the tangent vector ``v`` of ``c_i`` relative to
``c_{i-1}``, so tilting a joint out of its bending plane by ``q`` raises
the angle by ``q^2 / (2 phi)``, to which any linearization is blind; on
densely sampled curves (milliradians per sample) Gauss-Newton's steps
tilt by far more than ``phi`` and the cost explodes (measured on a
1000-sample GShape edit lifted to 3-D: 0.028 to 19 in the first step), after
which the damping grows until the descent crawls. The solver therefore adds a per-term curvature
``K_i q_i^2`` for the tilt, ``K_i`` the secant of the cone along the last
step (:func:`_cone_curvature`, between the Newton curvature and the
tangent-plane majorizer): steps out of the plane are kept to what the cone
allows while the rest of the step is free (the same first step: 0.028 to
0.0013). Measured (the benchmark's edit, lifted): n = 1000 converges in 13
iterations, n = 10^4 in 23. In 1-D the angles are 0 or pi
and cannot change continuously: only the length ratios act, and the result
keeps every reversal of the start.

Local minima
------------
The angle of eq 17 is unsigned, so in 2-D a turn mirrored at the incoming
segment costs nothing: wherever the needed angle change is comparable with
the reference's own turn (densely sampled curves turn by a few milliradians
per sample), each sample has two branches separated by a ridge at zero
turn, and eq 21 has many local minima. On the 30 LASA shapes with a
compressing edit, descents that differ only in their damping schedule end
in minima up to 45x apart. The exact solver therefore descends twice in
2-D (directly, and via the smooth signed-angle version of eq 21) and keeps
the better result; it finds a local minimum, not a certified global one.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from laptraj.solvers.arap.cyclic import normal_equations
from laptraj.solvers.arap.geometry import (
    COLLINEAR_SINE,
    _columns,
    _complement,
    _dot,
    _Edges,
    _edges,
    _turning,
    _wrapped,
    _wrapped_columns,
)
from laptraj.solvers.arap.linearization import (
    _bend_directions,
    _edge_to_sample_blocks,
    _linearize,
)
from laptraj.solvers.arap.normal import (
    _MAX_DAMPING,
    STALL_DECREASE,
    STALL_ITERATIONS,
    STALL_RATIO,
    _damped_step,
    _Damping,
    warm_damping,
)
from laptraj.solvers.arap.objective import (
    _cost_and_edges,
    _reference_terms,
    _Report,
    _residuals,
    _Terms,
)
from laptraj.solvers.arap.planar import _planar_gradient, _planar_pieces, _planar_system
from laptraj.solvers.lapack import lapack as _lapack

#: relaxed: switch from Gauss-Newton to Newton steps once an accepted step
#: lowers the cost by less than this fraction (d <= 2), or NEWTON_PATIENCE
#: accepted steps in a row do (d >= 3, where the first steps are often
#: small while the cone curvature is large).
NEWTON_SWITCH = 1e-2

NEWTON_PATIENCE = 3

#: relaxed, 2-D: tolerance of the signed-angle stepping stone.
SIGNED_TOLERANCE = 1e-3

#: relaxed: above this many samples, solve coarse to fine.
MULTILEVEL_SIZE = 3000

COARSENING = 8

_DAMPING0_CONE = 1e-6  # the same, d >= 3

_CONE_INITIAL = 1.0  # the cone curvature K at the start (the majorizer)

_CONE_DECAY = 0.5  # K falls by at most this factor per accepted step

_DAMPING_FLOOR = 1e-8  # d >= 3: lambda after a rejected or poor step is at least this

#: relaxed, 2-D open paths: after an accepted step that lowered the cost by at
#: most CONFIRM_AFTER (relative), with a damping of at most CONFIRM_DAMPING,
#: the descent ends when the next step, predicted with the factorization of
#: the last one, would lower the cost by no more than its rounding error, or
#: in a warm descent (near a minimum found before) by at most CONFIRM_FRACTION
#: of the tolerance (relative): see :meth:`_Descent._confirmed`.
CONFIRM_FRACTION = 0.1

CONFIRM_AFTER = 1e-3

CONFIRM_DAMPING = 1e-12

#: relaxed, 2-D open paths: a descent given a nearby descent's factorization
#: takes at most CHORD_STEPS chord steps from it (:meth:`_Descent.try_chord`),
#: each lowering the cost by its model's prediction to within CHORD_RATIO;
#: then it factorizes its own systems (a factorization that a later descent
#: starts from). Measured on a replanning loop (LASA, n = 1000, the goal moving
#: a little every step): one chord step and its confirmation end 86% of the
#: solves; allowing more chord steps lets the factorization age, and solves
#: then take 2-3 of them.
CHORD_RATIO = 0.25

CHORD_STEPS = 1


@dataclasses.dataclass(frozen=True)
class _Cone:
    """What the cone curvature of the angle terms (d >= 3) needs, per term.

    For a step ``(da, db)`` on ``a = c_{i-1}``, ``b = c_i``,
    ``q = sqrt(weight) |plane (db / |b| - cos da / |a|)|`` is the angle by
    which it tilts ``b`` against ``a`` out of their bending plane, seen from
    the nearer tip of the cone (``phi = 0`` or ``pi``): the first-order
    change of the tangent vector ``log_u(ub)`` perpendicular to itself,
    ``u = ua`` or ``-ua``, whose length is the distance ``t`` to that tip;
    ``weight = (t / sin phi)^2``.
    """

    weight: np.ndarray  # (m,), 0 for terms left out
    plane: np.ndarray  # (d, d, m) projectors onto the complement of the bending plane
    cos: np.ndarray  # (m,)
    phi: np.ndarray  # (m,) modified turning angles
    la: np.ndarray  # (m,)
    lb: np.ndarray  # (m,)


def _cone(edges: _Edges, terms: _Terms, turning: tuple | None = None, bend=None) -> _Cone:
    """The cone of the terms at ``edges``; ``turning``: their ``(cos, sin, side)`` (of
    :func:`_turning`) and ``bend`` their :func:`_bend_directions`, when already computed."""
    ua, ub = edges.units[:, :-1], edges.units[:, 1:]
    if turning is None:
        cos, sin, phi, side = _turning(ua, ub)
    else:  # (the angle as _turning makes it)
        cos, sin, side = turning
        phi = np.arctan2(sin, cos)
    w = _bend_directions(ua, sin, side, terms) if bend is None else bend
    ok = terms.active & ~edges.degenerate[:-1] & ~edges.degenerate[1:]
    tip = np.minimum(phi, np.pi - phi)
    ratio = np.where(sin > COLLINEAR_SINE, tip / np.maximum(sin, np.finfo(float).tiny), 1.0)
    return _Cone(np.where(ok, ratio * ratio, 0.0), _complement(ua, w), cos, phi,
                 edges.lengths[:-1], edges.lengths[1:])


def _cone_blocks(cone: _Cone, curvature: np.ndarray) -> dict:
    """Sample blocks of ``sum_i curvature_i q_i^2`` (see :class:`_Cone`)."""
    return _edge_to_sample_blocks(*_cone_edge_blocks(cone, curvature))


def _cone_edge_blocks(cone: _Cone, curvature: np.ndarray) -> tuple:
    """``(haa, hbb, hab)`` of ``sum_i curvature_i q_i^2`` on the edges ``a``, ``b`` of each
    term (:meth:`~.normal._NormalEquations.assemble_edges`' ``edge_curvature``)."""
    k = curvature * cone.weight
    scale_a = cone.cos / cone.la
    inv_b = 1.0 / cone.lb
    return ((k * scale_a * scale_a) * cone.plane, (k * inv_b * inv_b) * cone.plane,
            (-k * scale_a * inv_b) * cone.plane)


def _cone_curvature(cone: _Cone, terms: _Terms, g: np.ndarray, move: np.ndarray) -> np.ndarray:
    """Per-term curvature ``K`` in ``q`` that the cone of eq 17 shows along a step.

    Near its tip the angle is ``t = sqrt(p^2 + q^2)`` (``t`` = phi, or pi -
    phi near pi), with ``p`` the in-plane part after the step (linearized)
    and ``q`` the tilt out of the plane (:class:`_Cone`), so the angle term
    is ``(t_ref - sqrt(p^2 + q^2))^2``: a cone-tipped surface that no
    linearization sees. Gauss-Newton counts the tilt as free, while it
    changes the angle by about ``q^2 / (2 t)``, unbounded relative to the
    term as ``t -> 0`` (densely sampled curves turn by milliradians per
    sample). The quadratic ``p``-model plus ``K q^2`` is exact along the
    step for ``K = 1 - 2 t_ref / (p + sqrt(p^2 + q^2))``; it lies between the
    Newton curvature ``1 - t_ref / p`` (small ``q``) and 1 (large ``q``:
    the tangent-plane majorizer ``|v - t_ref v / |v||^2`` of the term as a
    function of the tangent vector ``v``). Returned clipped to [0, 1].
    ``g`` (R, 3, d, m) are the sample gradients (row 0, the angle, is
    used), ``move`` (d, n) the step.
    """
    m = len(cone.phi)
    change = g[0, 0] * move[:, :m]
    change += g[0, 1] * move[:, 1 : m + 1]
    change += g[0, 2] * move[:, 2:]
    after = cone.phi - np.sum(change, axis=0)  # theta = phi_ref - phi
    near = cone.phi <= 0.5 * np.pi
    p = np.abs(np.where(near, after, np.pi - after))
    t_ref = np.where(near, terms.phi, np.pi - terms.phi)
    tilt = (move[:, 2:] - move[:, 1:-1]) / cone.lb
    tilt -= (cone.cos / cone.la) * (move[:, 1:-1] - move[:, :-2])
    tilt = np.einsum("ijm,jm->im", cone.plane, tilt)
    q2 = cone.weight * _dot(tilt, tilt)
    curvature = 1.0 - 2.0 * t_ref / np.maximum(p + np.sqrt(p * p + q2), np.finfo(float).tiny)
    return np.clip(curvature, 0.0, 1.0)


def _rounding(edges: _Edges, terms: _Terms, sqrt_mu: float, magnitude: float):
    """Rounding errors (variances) of the two residuals of every term, each (m,).

    A coordinate of size ``magnitude`` is known to ``eps * magnitude``; the
    angle of a term then moves by about that over its segment lengths, the
    ratio residual by that times ``sqrt(mu) e^|l|``. A cost below the sum of
    these cannot be told from zero (see :func:`_levenberg_marquardt`).
    """
    la, lb = edges.lengths[:-1], edges.lengths[1:]
    error = np.finfo(float).eps * magnitude * (1.0 / la + 1.0 / lb)
    error = np.where(terms.active, error * error, 0.0)
    dl = np.minimum(np.abs(np.log(lb / la) - terms.dlog), 300.0)
    return error, error * (sqrt_mu * sqrt_mu) * np.exp(2.0 * dl)


def _cost_parts(columns: np.ndarray, terms: _Terms, sqrt_mu: float):
    """Cost, the part of it that no continuous motion changes (d == 1), the edges,
    and the residuals with their pieces (what :func:`_linearize` reuses)."""
    edges = _edges(columns, terms.tol)
    residuals = _residuals(
        edges.units[:, :-1], edges.lengths[:-1], edges.units[:, 1:], edges.lengths[1:],
        terms, sqrt_mu,
    )
    theta, s, _ = residuals
    angles = float(np.dot(theta, theta))
    fixed_part = angles if len(columns) == 1 else 0.0
    return angles + float(np.dot(s, s)), fixed_part, edges, residuals


def _start(columns, terms, sqrt_mu, system, damping0: float | None = None):
    """A descent's start: cost, its fixed part, edges, residuals, magnitude, floor, damping.

    ``damping0``: the initial ``lambda`` (default: the cold start's).
    """
    d = len(columns)
    cost, fixed_part, edges, residuals = _cost_parts(columns, terms, sqrt_mu)
    magnitude = float(np.max(np.abs(columns)))
    floor = float(np.sum(np.add(*_rounding(edges, terms, sqrt_mu, magnitude))))
    damping = (_Damping(system.size, system.k) if d < 3
               else _Damping(system.size, system.k, _DAMPING0_CONE, _DAMPING_FLOOR))
    if damping0 is not None:
        damping.value = max(damping0, damping.floor)
    return cost, fixed_part, edges, residuals, magnitude, floor, damping


def _accepted_stop(decrease, variable, floor, last_decrease, slow, tolerance):
    """The convergence tests after an accepted step; ``(slow, relative, stop or None)``.

    ``variable`` is the cost that motion can change, ``slow`` the run of
    crawling steps so far (see :func:`_levenberg_marquardt`).
    """
    relative = decrease / (variable + decrease)
    shrink = decrease / last_decrease
    crawl = relative <= STALL_DECREASE and shrink > STALL_RATIO
    slow = slow + 1 if crawl else 0
    # A crawl shrinking geometrically by ``shrink`` has at most
    # ``relative * shrink / (1 - shrink)`` left to gain.
    tail = crawl and shrink < 1.0 and relative * shrink <= STALL_DECREASE * (1.0 - shrink)
    stop = None
    if variable <= floor:
        stop = "cost at its rounding floor"
    elif relative <= tolerance:
        stop = "relative decrease at most the tolerance"
    elif slow >= STALL_ITERATIONS or tail:
        stop = "progress stalled"
    return slow, relative, stop


def _cost_noise(edges, terms, sqrt_mu, magnitude, r, cost):
    """The cost's rounding floor and error, ``2 sqrt(sum r^2 var(r)) + sum var(r)``."""
    angle_var, ratio_var = _rounding(edges, terms, sqrt_mu, magnitude)
    floor = float(np.sum(angle_var + ratio_var))
    r2 = r * r
    noise = 2.0 * math.sqrt(float(r2[0] @ angle_var + r2[1] @ ratio_var))
    return floor, noise + floor + 4.0 * np.finfo(float).eps * cost


def _levenberg_marquardt(start, terms, system, sqrt_mu, max_iterations, tolerance,
                         damping0: float | None = None, factor: tuple | None = None,
                         warm: bool = False):
    """Damped (Gauss-)Newton on eq 21, component-major points (d, n), any d.

    Every iteration is one banded Cholesky solve of ``(A + lambda D) step =
    -J^T r`` with Moré's scaling ``D`` (:class:`_Damping`) and Nielsen's
    update of ``lambda`` from the ratio of actual to predicted decrease. A
    step is taken only if the true cost decreases, so the result is never
    worse than the start. ``A`` is Gauss-Newton while the cost falls fast;
    once an accepted step lowers it by less than ``NEWTON_SWITCH``
    (relative) the second-order terms are added (Newton), which turns the
    linear convergence of Gauss-Newton on a nonzero-residual problem into a
    quadratic one. In d >= 3, ``A`` also holds the cone curvature of the
    angle terms, ``sum K_i q_i^2`` (:func:`_cone_curvature`): ``K_i`` starts
    at 1 (a majorizer), is set after every trial to the curvature the cone
    showed along that step, and at most halves per accepted step, so it
    fades as the steps shrink, and Gauss-Newton keeps its quadratic
    convergence on the zero-residual problems of d >= 3 (module docstring).

    Converged: the cost is at its rounding floor (:func:`_rounding`; the
    usual end in d >= 3, where the minimum is mostly 0); a rejected step's
    predicted decrease, or a step's actual one (that step is then not
    taken), is below the rounding error of the cost; an accepted step
    lowers the cost by at most ``tolerance`` (relative), or (2-D open
    paths) the next step, predicted with the last factorization, would
    (:meth:`_Descent._confirmed`); or
    ``STALL_ITERATIONS`` accepted steps in a row each lower it by at most
    ``STALL_DECREASE`` without shrinking fast (the rounding-limited crawl of
    very long stretches, condition ~ stretch length^4), or one such step
    shrinking geometrically so that the decrease still to come (the
    geometric series' tail) is at most ``STALL_DECREASE``; or no step can
    lower the cost. In 1-D the angles
    (0 or pi) cannot change continuously: the tests see the length-ratio
    part of the cost only.

    ``warm``: the start is near a minimum a nearby descent found (a
    replanning step): on a 2-D open path the descent ends once the next
    step's predicted decrease is at most ``CONFIRM_FRACTION`` of the
    tolerance (:meth:`_Descent._confirmed`), and ``factor``, ``(factorization,
    lambda, D)`` of that descent's last damped matrix (lower band storage,
    the one ``_damped_step`` leaves in ``system.work``), gives it chord steps
    (:meth:`_Descent.try_chord`) before it factorizes its own. The report's
    ``factor`` is this descent's last (the factorization in
    ``system.work``), or None.
    """
    points = start.copy()
    begin = _start(system.columns(points), terms, sqrt_mu, system, damping0)
    cost, fixed_part, floor = begin[0], begin[1], begin[5]
    report = _Report(cost=cost, damping=begin[6].value)
    if cost - fixed_part <= floor:
        report.converged, report.stop = True, "cost at its rounding floor"
        return points, report
    lm = _Descent(points, begin, terms, system, sqrt_mu)
    lm.warm = warm
    if warm and factor is not None and lm.planar:
        lm.chords, lm.factored = True, factor
        lm.chord = lm.chord_step()
    while report.iterations < max_iterations:
        report.iterations += 1
        if lm.chord is not None:
            if _stopped(report, lm.try_chord(tolerance)):
                break
            continue
        lm.build()
        step, predicted = _damped_step(lm.band, lm.grad, lm.damping, system.u, system.work,
                                       system.lower)
        if step is None:
            lm.indefinite()
            continue
        lm.factored = (system.work, lm.damping.value, lm.damping.weights)
        if _stopped(report, lm.try_step(step, predicted, tolerance)):
            break
    report.cost, report.damping = lm.cost, lm.damping.value
    report.factor = lm.factored if lm.factored is not None and \
        lm.factored[0] is system.work else None
    return lm.points, report


def _stopped(report, stop: str | None) -> bool:
    """Record on ``report`` why a descent converged, if ``stop`` says it did."""
    if stop is None:
        return False
    report.converged, report.stop = True, stop
    return True


class _Descent:
    """The state of one :func:`_levenberg_marquardt` descent between iterations.

    ``fresh``: the points moved (linearize again); ``stale``: the cone
    curvature changed (assemble the normal equations again).
    """

    def __init__(self, points, begin, terms, system, sqrt_mu):
        d = points.shape[0]
        (self.cost, self.fixed_part, self.edges, self.residuals, self.magnitude, self.floor,
         self.damping) = begin
        self.points, self.terms, self.system, self.sqrt_mu = points, terms, system, sqrt_mu
        self.cone_on = d > 2
        self.curvature = np.full(len(terms.phi), _CONE_INITIAL)  # the cone curvature K (d >= 3)
        self.patience = 1 if d < 3 else NEWTON_PATIENCE
        self.second_order = False
        self.fresh = self.stale = True
        self.slow = self.slow_gauss_newton = 0
        self.last_decrease = math.inf
        self.planar = d == 2 and system.k == 2 and system.open_path
        self.cone: Any = None
        self.lin: Any = None
        self.blocks: Any = None
        self.edge_blocks: Any = None
        self.r: Any = None
        self.band: Any = None
        self.grad: Any = None
        #: (factorization, damping, scaling) of the last damped matrix factorized
        #: (system.work, or a nearby descent's: see ``chords``).
        self.factored: Any = None
        #: What :meth:`_confirmed` computed at the current points (reused by build).
        self.ahead: Any = None
        #: Chord steps: while the factorization in hand (a nearby descent's) makes
        #: good progress, take its steps rather than factorizing (:meth:`try_chord`).
        self.chords = False
        self.warm = False  # see _levenberg_marquardt
        self.chord: Any = None  # (step, predicted) from ``factored`` at the current points
        self.chord_steps = 0

    def build(self) -> None:
        """The damped system's band, gradient and scaling, rebuilt as far as needed."""
        if self.fresh and self.planar:  # the same system, straight from the residuals
            pieces, grad = self.ahead if self.ahead is not None else (None, None)
            self.r, self.band, self.grad, diag = _planar_system(
                self.edges, self.terms, self.sqrt_mu, self.second_order, self.system,
                self.residuals, pieces, grad)
            self.ahead = None
            self.damping.rescale(diag)
            self.fresh = self.stale = False
        if self.fresh:
            self.relinearize()
        if self.stale:
            self.assemble()

    def relinearize(self) -> None:
        """The residuals' linearization at the current points."""
        lin = self.lin = _linearize(self.edges, self.terms, self.sqrt_mu, self.second_order,
                                    tilt=not self.cone_on, residuals=self.residuals)
        self.r = lin.r
        # 2-D Newton terms act on the edges a and b only: added as such.
        self.blocks = None if lin.haa is None or lin.hab is None else _edge_to_sample_blocks(
            lin.haa, lin.hbb, lin.hab)
        self.edge_blocks = (None if lin.haa is None or lin.hab is not None
                            else (lin.haa, lin.hbb))
        self.cone = _cone(self.edges, self.terms) if self.cone_on else None
        self.fresh, self.stale = False, True

    def assemble(self) -> None:
        """The normal equations from the linearization and the cone curvature."""
        lin, blocks = self.lin, self.blocks
        if self.cone is not None:
            extra = _cone_blocks(self.cone, self.curvature)
            if blocks is not None:
                extra = {key: blocks[key] + value if key in blocks else value
                         for key, value in extra.items()}
            self.band, self.grad, diag = self.system.assemble_edges(
                lin.x, lin.y, lin.r, extra, self.edge_blocks)
        else:
            self.band, self.grad, diag = self.system.assemble_edges(
                lin.x, lin.y, lin.r, blocks, self.edge_blocks)
        self.damping.rescale(diag)
        self.stale = False

    def indefinite(self) -> None:
        """No step from this system: drop the Newton terms (d >= 3) or damp more."""
        if self.cone_on and self.second_order:  # indefinite: back to Gauss-Newton for now
            self.second_order, self.fresh, self.slow_gauss_newton = False, True, 0
        else:
            self.damping.rejected()

    def try_step(self, step, predicted, tolerance):
        """Take ``step`` if it lowers the true cost; why the descent stops, or None."""
        system = self.system
        move = system.move(step)
        trial = self.points + move
        parts = _cost_parts(system.columns(trial), self.terms, self.sqrt_mu)
        shown: Any = None
        if self.cone is not None:
            x, y = self.lin.x, self.lin.y
            angle_rows = np.stack((-x[:1], x[:1] - y[:1], y[:1]), axis=1)
            shown = _cone_curvature(self.cone, self.terms, angle_rows, system.columns(move))
        if parts[0] < self.cost:
            return self._accept(trial, parts, predicted, shown, tolerance)
        return self._reject(predicted, shown)

    def _accept(self, trial, parts, predicted, shown, tolerance, chord: bool = False):
        trial_cost, trial_fixed, trial_edges, trial_residuals = parts
        decrease = self.cost - trial_cost
        if decrease <= STALL_DECREASE * (trial_cost - trial_fixed + decrease) and \
                decrease <= self._noise():
            # Lower by less than the cost's rounding error: not known to be better.
            # A crawl of very long stretches (whose smooth modes the solves resolve
            # only to rounding), or the last step of a converged descent, which
            # would make the result depend on the rounding of the start (taking
            # such a step moved a flat valley's minimum by 2.5e-8 of the edit).
            # The descent ends where it is.
            return "no step lowers the cost beyond rounding"
        if not chord:  # a chord step's damping is the factorization's
            self.damping.accepted(decrease / predicted if predicted > 0 else 0.0)
        self.points, self.cost, self.fixed_part, self.edges = (trial, trial_cost, trial_fixed,
                                                               trial_edges)
        self.residuals = trial_residuals
        self.fresh = True
        self.ahead = None
        if self.cone_on:
            self.curvature = np.maximum(shown, _CONE_DECAY * self.curvature)
        variable = self.cost - self.fixed_part
        if variable <= 100.0 * self.floor:  # near the floor: refresh it
            self.floor = float(np.sum(np.add(*_rounding(self.edges, self.terms, self.sqrt_mu,
                                                        self.magnitude))))
        self.slow, relative, stop = _accepted_stop(decrease, variable, self.floor,
                                                   self.last_decrease, self.slow, tolerance)
        self.last_decrease = decrease
        if (stop is None and self.planar and relative <= CONFIRM_AFTER
                and self.factored is not None and self.factored[1] <= CONFIRM_DAMPING):
            stop = self._confirmed(tolerance * CONFIRM_FRACTION * variable if self.warm
                                   else None)
        if stop is not None:
            return stop
        self.slow_gauss_newton = self.slow_gauss_newton + 1 if relative < NEWTON_SWITCH else 0
        if self.slow_gauss_newton >= self.patience and not self.second_order:
            self.second_order = True
        return None

    def chord_step(self):
        """``(step, predicted)`` of the model ``factored`` at the current points (its
        gradient kept for the next system), or None."""
        if self.ahead is None:
            pieces = _planar_pieces(self.edges, self.terms, self.sqrt_mu, self.residuals)
            self.ahead = (pieces, _planar_gradient(pieces, self.system))
        grad = self.ahead[1]
        matrix, value, weights = self.factored
        solution, info = _lapack().dpbtrs(matrix, -grad[:, None], lower=1)
        if info != 0:
            return None
        step = solution[:, 0]
        predicted = float(-grad @ step + value * (step * weights) @ step)
        return (step, predicted) if math.isfinite(predicted) and predicted > 0 else None

    def try_chord(self, tolerance):
        """Take the chord step (:attr:`chord`) if it lowers the cost.

        A chord step reuses a nearby descent's factorization (a replanning
        step's, whose start is near the last minimum): it leaves the damping
        as it is. After ``CHORD_STEPS`` of them, or once one is rejected or
        falls short of its model by more than ``CHORD_RATIO``, the descent
        factorizes its own systems. Why the descent stops, or None.
        """
        step, predicted = self.chord
        self.chord = None
        system = self.system
        trial = self.points + system.move(step)
        parts = _cost_parts(system.columns(trial), self.terms, self.sqrt_mu)
        decrease = self.cost - parts[0]
        if not decrease > 0:
            self.chords, self.factored = False, None
            return None
        self.chord_steps += 1
        if abs(decrease / predicted - 1.0) > CHORD_RATIO or self.chord_steps >= CHORD_STEPS:
            self.chords = False
        return self._accept(trial, parts, predicted, None, tolerance, chord=True)

    def _confirmed(self, enough: float | None) -> str | None:
        """Whether the next step would lower the cost by at most ``enough`` (None: the
        cost's rounding error), predicted with the factorization of the step just
        taken (2-D open paths).

        Near a minimum (the step just taken was tiny and hardly damped) the
        model's matrix hardly changes from one step to the next, so the
        model decrease ``-g^T s + lambda s^T D s`` of ``s = -(A + lambda D)^-1
        g``, with the new gradient ``g`` and the last step's ``A + lambda D``,
        is the next step's predicted decrease: one banded back-substitution
        instead of a new system, its factorization and a trial (the
        confirming step of a warm-started solve, or the last of a converged
        descent). The gradient is kept for the next system. Ending when no
        step can gain more than the cost's rounding error is what a rejected
        step's test would conclude an iteration later (:meth:`_reject`).
        """
        chord = self.chord_step()
        if chord is not None and enough is None:
            if chord[1] <= self._noise():
                return "no step lowers the cost beyond rounding"
        elif chord is not None and chord[1] <= enough:
            return "the next step's predicted decrease at most the tolerance"
        if self.chords:
            self.chord = chord
        return None

    def _noise(self) -> float:
        """The rounding error of the cost at the current points (:func:`_cost_noise`)."""
        theta, s = self.residuals[0], self.residuals[1]
        return _cost_noise(self.edges, self.terms, self.sqrt_mu, self.magnitude,
                           np.stack((theta, s)), self.cost)[1]

    def _reject(self, predicted, shown):
        self.floor, noise = _cost_noise(self.edges, self.terms, self.sqrt_mu, self.magnitude,
                                        self.r, self.cost)
        if predicted <= noise or self.damping.value > _MAX_DAMPING:
            # Nothing representable left to gain.
            return "no step lowers the cost beyond rounding"
        if self.cone_on and np.any(shown > self.curvature):
            self.curvature = np.maximum(shown, self.curvature)
            self.stale = True
        self.damping.rejected()
        return None


def _relaxed_exact(start, reference, free, sqrt_mu, max_iterations, tolerance,
                   closed: bool = False):
    """The exact relaxed ARAP solver; ``start`` and the result are (n, d).

    Long trajectories (more than ``MULTILEVEL_SIZE`` samples) are solved
    coarse to fine (:func:`_relaxed_multilevel`), others by
    :func:`_relaxed_two_paths`. ``closed``: the path is a loop (a term at
    every sample, :mod:`laptraj.solvers.arap.cyclic`).
    """
    if len(start) > MULTILEVEL_SIZE and free.any():
        return _relaxed_multilevel(start, reference, free, sqrt_mu, max_iterations, tolerance,
                                   closed)
    return _relaxed_two_paths(start, reference, free, sqrt_mu, max_iterations, tolerance,
                              closed)


def _relaxed_multilevel(start, reference, free, sqrt_mu, max_iterations, tolerance,
                        closed: bool = False):
    """:func:`_coarse_to_fine` with the exact solver on the coarse level and one
    Levenberg-Marquardt descent (:func:`_descend`) on the fine one."""

    def refine(guess, terms, damping):
        return _descend(guess, reference, terms, free, sqrt_mu, max_iterations, tolerance,
                        closed, damping=damping)

    return _coarse_to_fine(start, reference, free, sqrt_mu, max_iterations, tolerance, closed,
                           _relaxed_exact, _relaxed_two_paths, refine)


def _coarse_to_fine(start, reference, free, sqrt_mu, max_iterations, tolerance, closed,
                    solve, single, refine):
    """Coarse to fine: solve on every ``COARSENING``-th sample, then refine.

    Between two constrained samples the Gauss-Newton matrix behaves like a
    discrete fourth derivative, so its condition number grows like
    ``(samples per stretch)^4``: at n = 1e5 the slow, smooth modes of a
    damped step are lost to rounding and Levenberg-Marquardt crawls. The
    coarse problem (constrained samples and endpoints always kept) finds
    those modes accurately (by ``solve``, with the arguments of this
    function); its displacement, interpolated by a cubic spline in the
    sample index, starts the descent on the full problem (``refine(guess,
    terms, damping)``), which then only has to fix the well-conditioned
    detail. The guess is near a minimum, so in d <= 2 the fine descent
    continues with the damping the coarse one ended with
    (:func:`~laptraj.solvers.arap.normal.warm_damping`; a cold start's
    holds the smooth modes back for several solves). The result is never
    worse than ``start``. A loop (``closed``) is coarsened to a loop and its
    displacement interpolated by a periodic spline. When coarsening would
    not halve the problem (mostly constrained samples), ``single`` solves it
    as it is.
    """
    from scipy.interpolate import CubicSpline

    n, d = start.shape
    keep = np.zeros(n, dtype=bool)
    keep[::COARSENING] = True
    keep[-1] = True
    keep[~free] = True
    coarse = np.flatnonzero(keep)
    if 2 * len(coarse) > n:  # mostly constrained samples: coarsening would not shrink it
        return single(start, reference, free, sqrt_mu, max_iterations, tolerance, closed)
    coarse_result, coarse_report = solve(start[coarse], reference[coarse], free[coarse],
                                         sqrt_mu, max_iterations, tolerance, closed)
    change = coarse_result - start[coarse]
    if closed:
        shift = CubicSpline(np.append(coarse, n), np.vstack((change, change[:1])),
                            bc_type="periodic")(np.arange(n))
    else:
        shift = CubicSpline(coarse, change)(np.arange(n))
    guess = start + shift
    guess[~free] = start[~free]
    terms = _reference_terms(_wrapped(reference, closed))
    result, report = refine(guess, terms, warm_damping(coarse_report.damping) if d < 3 else None)
    report.iterations += coarse_report.iterations
    start_cost = _cost_and_edges(_columns(_wrapped(start, closed)), terms, sqrt_mu)[0]
    if report.cost > start_cost:  # the coarse guess led astray: descend from the start
        result, again = refine(start, terms, None)
        again.iterations += report.iterations
        report = again
    return result, report


def _descend(start, reference, terms, free, sqrt_mu, max_iterations, tolerance,
             closed: bool = False, system=None, damping: float | None = None,
             factor: tuple | None = None, warm: bool = False):
    """One descent on eq 21 from ``start`` (n, d), in the full space.

    ``system``: the normal equations of ``free`` (and ``closed``) to reuse
    (made here when None). ``damping``: the initial ``lambda`` (default the
    cold start's, ``_DAMPING0``); a warm start near the last minimum
    continues with the damping that descent ended with (its
    ``report.damping``); ``warm`` and ``factor`` (a copy of that descent's
    ``report.factor``): see :func:`_levenberg_marquardt`.
    """
    n, d = start.shape
    if system is None:
        system = normal_equations(n, d, free, closed)
    result, report = _levenberg_marquardt(
        _columns(start), terms, system, sqrt_mu, max_iterations, tolerance, damping, factor,
        warm)
    return result.T.copy(), report


def _relaxed_two_paths(start, reference, free, sqrt_mu, max_iterations, tolerance,
                       closed: bool = False):
    """Relaxed ARAP at moderate n; ``start`` and the result are (n, d).

    2-D: descends (a) directly from the start and (b) first on the smooth
    signed-angle version of eq 21 (to ``SIGNED_TOLERANCE``) and then on
    eq 21 itself, and returns the better of the two local minima (see
    "Local minima" in the module docstring). Other d: one descent (in
    d >= 3 a turn can change continuously through the third dimension, so
    there are no mirror branches to choose between).

    Every descent only takes cost-lowering steps, so the result is never
    worse than the start.
    """
    n, d = start.shape
    terms = _reference_terms(_wrapped(reference, closed))
    columns = _columns(start)
    if not free.any():
        cost = _cost_and_edges(_wrapped_columns(columns) if closed else columns, terms,
                               sqrt_mu)[0]
        return start.copy(), _Report(converged=True, cost=cost, stop="no free sample")
    system = normal_equations(n, d, free, closed)
    best, report = _levenberg_marquardt(columns, terms, system, sqrt_mu, max_iterations, tolerance)
    if d == 2 and report.cost > 0.0:
        signed = _reference_terms(_wrapped(reference, closed), signed=True)
        guess, guess_report = _levenberg_marquardt(
            columns, signed, system, sqrt_mu, max_iterations, max(tolerance, SIGNED_TOLERANCE)
        )
        # From near the signed minimum, with the damping that descent ended with.
        other, other_report = _levenberg_marquardt(
            guess, terms, system, sqrt_mu, max_iterations, tolerance,
            warm_damping(guess_report.damping)
        )
        total = report.iterations + guess_report.iterations + other_report.iterations
        if other_report.cost < report.cost:
            best, report = other, other_report
        report.iterations = total
    return best.T.copy(), report
