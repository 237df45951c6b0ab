"""The paper's relaxed fast ARAP (method ``"relaxed-fast"``, seed paper IV-C).

Gauss-Newton on eq 21 with the paper's three restrictions of the search
space: each sample moves in the plane of its two segments, only samples
that moved last step (and their neighbours) are updated, and samples with
a tiny gradient are left out (:func:`_relaxed_fast`). It shares the
linearization and the banded normal equations with the exact solver
(:mod:`laptraj.solvers.arap.lm`).
"""

from __future__ import annotations

import numpy as np

from laptraj.solvers.arap.cyclic import normal_equations
from laptraj.solvers.arap.geometry import (
    COLLINEAR_SINE,
    _columns,
    _dot,
    _Edges,
    _edges,
    _perpendicular,
    _wrapped,
    _wrapped_columns,
)
from laptraj.solvers.arap.linearization import _linearize, _sample_gradients
from laptraj.solvers.arap.lm import MULTILEVEL_SIZE, _coarse_to_fine
from laptraj.solvers.arap.normal import (
    _MAX_DAMPING,
    STALL_DECREASE,
    STALL_ITERATIONS,
    _damped_step,
    _Damping,
    _NormalEquations,
)
from laptraj.solvers.arap.objective import _reference_terms, _Report, _residuals, _Terms
from laptraj.solvers.arap.planar import _planar_system

#: relaxed-fast: a sample whose gradient, measured as the square root of its
#: predicted cost decrease ``sqrt(sum g^2 / diag(J^T J))``, is below this
#: fraction of the largest one gets no gradient (is not updated).
FAST_GRADIENT_THRESHOLD = 1e-12

#: relaxed-fast: a sample counts as moved when its step exceeds this fraction
#: of its local segment length; only moved samples and their neighbours are
#: updated in the next step.
FAST_STEP_THRESHOLD = 1e-3


def _plane_bases(points: np.ndarray, terms: _Terms, closed: bool = False) -> np.ndarray:
    """Orthonormal bases (d, 2, n) of the plane of ``c_{i-1}`` and ``c_i`` at each sample.

    ``points`` is component-major (d, n). Endpoints use the plane of their
    interior neighbour. Where the two segments are collinear the plane is
    completed with the reference's bending direction (or any perpendicular),
    as in the exact solver. ``closed``: a loop, every sample between its two
    cyclic neighbours (then ``terms`` are the loop's n terms).
    """
    if closed:  # the wrapped polyline's interior samples are the loop's samples
        wrapped = _plane_bases(_wrapped_columns(points), terms)
        return np.ascontiguousarray(wrapped[:, :, 1:-1])
    d, n = points.shape
    tol = terms.tol
    center = np.clip(np.arange(n), 1, n - 2)
    a = points[:, center] - points[:, center - 1]
    b = points[:, center + 1] - points[:, center]
    na = np.sqrt(_dot(a, a))
    nb = np.sqrt(_dot(b, b))
    first = np.where(na > tol, a / np.maximum(na, tol), b / np.maximum(nb, tol))
    lost = (na <= tol) & (nb <= tol)  # both segments degenerate
    first[:, lost] = np.eye(d)[:, :1]
    perp = b - _dot(b, first) * first
    norm = np.sqrt(_dot(perp, perp))
    ok = norm > COLLINEAR_SINE * np.maximum(nb, tol)
    second = perp / np.where(ok, norm, 1.0)
    bad = np.flatnonzero(~ok)
    if bad.size:
        second[:, bad] = _perpendicular(first[:, bad], terms.bend[:, center[bad] - 1])
    return np.stack((first, second), axis=1)


def _local_lengths(edges: _Edges, closed: bool = False) -> np.ndarray:
    """Mean length of the (one or two) segments at each sample, shape (n,) (``closed``:
    the edges of the wrapped polyline, n + 1 of them: two at every sample)."""
    lengths = edges.lengths
    middle = 0.5 * (lengths[:-1] + lengths[1:])
    return middle if closed else np.concatenate((lengths[:1], middle, lengths[-1:]))


def _relaxed_fast(start, reference, free, sqrt_mu, max_iterations, tolerance, paper_rules=True,
                  closed=False):
    """The paper's relaxed fast ARAP (:func:`_fast_descent`), coarse to fine on long
    trajectories.

    Above ``MULTILEVEL_SIZE`` samples (with the paper's rules), as the exact
    solver does (:func:`~laptraj.solvers.arap.lm._coarse_to_fine`): the same
    method on every ``COARSENING``-th sample finds the smooth modes, which a
    descent on the full problem, whose Gauss-Newton matrix has a condition
    number growing like ``(samples per stretch)^4``, would take many sweeps
    to move (measured on the benchmark's edit at n = 1e5: a single descent
    ends at 79x the exact solver's cost); one descent from the interpolated
    result then fixes the detail.
    """
    if paper_rules and len(start) > MULTILEVEL_SIZE and free.any():

        def solve(points, ref, mask, sm, iterations, tol, loop):
            return _relaxed_fast(points, ref, mask, sm, iterations, tol, closed=loop)

        def single(points, ref, mask, sm, iterations, tol, loop):
            return _fast_descent(points, ref, mask, sm, iterations, tol, closed=loop)

        def refine(guess, terms, damping):
            return _fast_descent(guess, reference, free, sqrt_mu, max_iterations, tolerance,
                                 closed=closed, damping0=damping)

        return _coarse_to_fine(start, reference, free, sqrt_mu, max_iterations, tolerance,
                               closed, solve, single, refine)
    return _fast_descent(start, reference, free, sqrt_mu, max_iterations, tolerance,
                         paper_rules, closed)


def _fast_descent(start, reference, free, sqrt_mu, max_iterations, tolerance, paper_rules=True,
                  closed=False, damping0: float | None = None):
    """The paper's relaxed fast ARAP: Gauss-Newton on a restricted search space.

    The three restrictions of seed paper IV-C, applied at every iteration:

    1. each sample moves only in the plane of ``c_{i-1}`` and ``c_i``: 2
       unknowns per sample whatever d (in 2-D no restriction);
    2. only samples that moved in the previous step (by more than
       ``FAST_STEP_THRESHOLD`` of their segment length) and their neighbours
       get a gradient; all others stay put;
    3. a sample whose gradient is below ``FAST_GRADIENT_THRESHOLD`` of the
       largest one is not updated.

    One damped Gauss-Newton descent, without second-order terms or the
    signed stepping stone. Measured on LASA: a
    gradient threshold that removes samples while the cost still falls
    freezes the chain's slow global modes (an absolute threshold of 1e-6
    ends at 5-230x the exact cost at the iteration limit; even 1e-8 of the
    largest gradient doubles it on Worm), hence the tiny default. In
    vectorized form the active set does not make an iteration cheaper; the
    savings are the single descent, Gauss-Newton iterations and, for d >= 3,
    2 unknowns per sample. An iteration assembles the normal equations once,
    from the residuals of the accepted trial (:func:`_restricted_system`).
    The cost gap to ``"relaxed"`` is reported by the tests and the benchmark.

    With ``paper_rules=False`` only restriction 1 applies. ``closed``: a loop
    (terms at every sample, :mod:`laptraj.solvers.arap.cyclic`). ``damping0``:
    the initial ``lambda`` (default the cold start's); the report's ``damping``
    is the one the descent ended with.
    """
    n, d = start.shape
    terms = _reference_terms(_wrapped(reference, closed))
    reduce = d > 2
    k = 2 if reduce else d
    system = normal_equations(n, k, free, closed)
    points = _columns(start)
    cost, edges, residuals = _cost_parts(system.columns(points), terms, sqrt_mu)
    report = _Report(cost=cost)
    if cost == 0.0 or not free.any():
        report.converged = True
        report.stop = "cost is 0" if cost == 0.0 else "no free sample"
        return start.copy(), report
    active = free.copy()
    damping = _Damping(system.size, system.k)
    if damping0 is not None:
        damping.value = damping0
    fresh = True
    slow = 0
    while report.iterations < max_iterations:
        if fresh:
            built = _restricted_system(system, (edges, residuals), points, terms, sqrt_mu,
                                       reduce, closed, free, active if paper_rules else None)
            if built is None:
                report.converged, report.stop = True, "no sample left to update"
                break
            updated, basis, band, grad, diag = built
            damping.rescale(diag)
            fresh = False
        report.iterations += 1
        step, predicted = _damped_step(band, grad, damping, system.u, system.work,
                                       system.lower)
        if step is None:
            damping.rejected()
            continue
        move = system.move(step)
        if basis is not None:  # back from the 2 in-plane unknowns to d coordinates
            move = np.einsum("dkn,kn->dn", basis, move)
        trial = points + move
        trial_cost, trial_edges, trial_residuals = _cost_parts(system.columns(trial), terms,
                                                               sqrt_mu)
        if trial_cost < cost:
            decrease = cost - trial_cost
            damping.accepted(decrease / predicted if predicted > 0 else 0.0)
            points, cost, edges, residuals = trial, trial_cost, trial_edges, trial_residuals
            fresh = True
            active = _moved_and_neighbours(updated, move, edges, closed)
            slow, stop = _fast_stop(decrease, cost, slow, tolerance)
            if stop is not None:
                report.converged, report.stop = True, stop
                break
        else:
            if predicted <= 4.0 * np.finfo(float).eps * cost or damping.value > _MAX_DAMPING:
                report.converged = True
                report.stop = "no step lowers the cost beyond rounding"
                break
            damping.rejected()
    report.cost, report.damping = cost, damping.value
    return points.T.copy(), report


def _cost_parts(columns: np.ndarray, terms: _Terms, sqrt_mu: float):
    """The cost at ``columns``, its edges and its residuals (what :func:`_linearize`
    reuses)."""
    edges = _edges(columns, terms.tol)
    residuals = _residuals(edges.units[:, :-1], edges.lengths[:-1], edges.units[:, 1:],
                           edges.lengths[1:], terms, sqrt_mu)
    theta, s, _ = residuals
    return float(np.dot(theta, theta) + np.dot(s, s)), edges, residuals


def _restricted_system(system, at, points, terms, sqrt_mu, reduce, closed, free, active):
    """The normal equations on the samples to update (restrictions 1-3), or None when
    there are none: ``(updated, basis, band, grad, diag)``. ``at``: the edges and
    residuals at ``points``."""
    system.set_free(free)
    basis, band, grad, diag = _gauss_newton(system, at, points, terms, sqrt_mu, reduce, closed)
    updated = _to_update(system, grad, diag, free, active)
    if not updated.any():
        return None
    if not np.array_equal(updated, free):
        # The samples not updated are held: identity rows and columns in the
        # same band (exactly the band assembled with only ``updated`` free).
        system.set_free(updated)
        system._hold_fixed(band, grad, diag)
    return updated, basis, band, grad, diag


def _gauss_newton(system, at, points, terms, sqrt_mu, reduce, closed):
    """``(basis, band, grad, diag)``: the Gauss-Newton system at ``points`` with the
    system's free samples. Without the plane restriction (d <= 2) from the
    gradients on the edges (:meth:`~._NormalEquations.assemble_edges`; 2-D open
    paths straight from the residuals, :func:`._planar_system`); in d > 2 from
    the gradients in the plane bases (``basis``, else None)."""
    edges, residuals = at
    if not reduce and system.open_path and system.k == 2:
        _, band, grad, diag = _planar_system(edges, terms, sqrt_mu, False, system, residuals)
        return None, band, grad, diag
    if not reduce:
        lin = _linearize(edges, terms, sqrt_mu, residuals=residuals)
        return None, *system.assemble_edges(lin.x, lin.y, lin.r)
    lin, g, basis = _gradients(at, points, terms, sqrt_mu, reduce, closed)
    return basis, *system.assemble(g, lin.r)


def _fast_stop(decrease: float, cost: float, slow: int, tolerance: float):
    """The convergence tests after an accepted step: ``(slow, why it stops or None)``."""
    relative = decrease / (cost + decrease)
    slow = slow + 1 if relative <= STALL_DECREASE else 0
    if relative <= tolerance or slow >= STALL_ITERATIONS:
        return slow, ("relative decrease at most the tolerance"
                      if relative <= tolerance else "progress stalled")
    return slow, None


def _gradients(at: tuple, points: np.ndarray, terms: _Terms, sqrt_mu: float, reduce: bool,
               closed: bool = False):
    """``(lin, g, basis)``: eq 21 linearized at ``points`` (d, n) (``at``: its edges
    and residuals), its per-sample gradient blocks and, when ``reduce`` (d > 2),
    the plane bases (restriction 1) that ``g`` is expressed in (else None)."""
    edges, residuals = at
    lin = _linearize(edges, terms, sqrt_mu, residuals=residuals)
    g, _ = _sample_gradients(lin)
    if not reduce:
        return lin, g, None
    basis = _plane_bases(points, terms, closed)
    m = len(terms.phi)  # the terms: those of the wrapped polyline on a loop
    term_bases = _wrapped_columns(basis.reshape(-1, basis.shape[2])).reshape(
        basis.shape[:2] + (-1,)) if closed else basis
    g = np.stack([_project(g[:, b], term_bases[:, :, b : b + m]) for b in range(3)], axis=1)
    return lin, g, basis


def _to_update(system: _NormalEquations, grad, diag, free: np.ndarray,
               active: np.ndarray | None) -> np.ndarray:
    """The samples updated this step: the free ones, and with the paper's rules
    (``active`` given) only those ``active`` whose gradient is not negligible
    (restrictions 2 and 3). ``grad`` and ``diag`` are the gradient and the
    Gauss-Newton diagonal with every ``free`` sample free."""
    updated = free.copy()
    if active is None:
        return updated
    # per sample, in the samples' own order (system.move: a loop's band is reordered)
    score = np.sum(system.move(grad) ** 2 / np.maximum(system.move(diag), 1e-300), 0)
    return updated & active & (score > FAST_GRADIENT_THRESHOLD**2 * score.max())


def _moved_and_neighbours(updated: np.ndarray, move: np.ndarray, edges: _Edges,
                          closed: bool = False) -> np.ndarray:
    """Restriction 2: the samples that moved by more than ``FAST_STEP_THRESHOLD``
    of their segment length, and their neighbours (cyclic ones on a loop)."""
    size = np.sqrt(_dot(move, move))
    moved = updated & (size > FAST_STEP_THRESHOLD * _local_lengths(edges, closed))
    active = moved.copy()
    active[1:] |= moved[:-1]
    active[:-1] |= moved[1:]
    if closed:
        active[0] |= moved[-1]
        active[-1] |= moved[0]
    return active


def _project(g: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """Gradients (R, d, m) expressed in per-sample plane bases (d, 2, m): (R, 2, m)."""
    return np.einsum("rdm,dkm->rkm", g, basis)
