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

from laptraj.solvers.arap.geometry import COLLINEAR_SINE, _columns, _dot, _Edges, _perpendicular
from laptraj.solvers.arap.linearization import _linearize, _sample_gradients
from laptraj.solvers.arap.normal import (
    _MAX_DAMPING,
    STALL_DECREASE,
    STALL_ITERATIONS,
    _damped_step,
    _Damping,
    _NormalEquations,
)
from laptraj.solvers.arap.objective import _cost_and_edges, _reference_terms, _Report, _Terms

#: relaxed-fast: a sample whose gradient, measured as the square root of its
#: predicted cost decrease ``sqrt(sum g^2 / diag(J^T J))``, is below this
#: fraction of the largest one gets no gradient (is not updated).
FAST_GRADIENT_THRESHOLD = 1e-12

#: relaxed-fast: a sample counts as moved when its step exceeds this fraction
#: of its local segment length; only moved samples and their neighbours are
#: updated in the next step.
FAST_STEP_THRESHOLD = 1e-3


def _plane_bases(points: np.ndarray, terms: _Terms) -> np.ndarray:
    """Orthonormal bases (d, 2, n) of the plane of ``c_{i-1}`` and ``c_i`` at each sample.

    ``points`` is component-major (d, n). Endpoints use the plane of their
    interior neighbour. Where the two segments are collinear the plane is
    completed with the reference's bending direction (or any perpendicular),
    as in the exact solver.
    """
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


def _local_lengths(edges: _Edges) -> np.ndarray:
    """Mean length of the (one or two) segments at each sample, shape (n,)."""
    lengths = edges.lengths
    return np.concatenate((lengths[:1], 0.5 * (lengths[:-1] + lengths[1:]), lengths[-1:]))


def _relaxed_fast(start, reference, free, sqrt_mu, max_iterations, tolerance, paper_rules=True):
    """The paper's relaxed fast ARAP: Gauss-Newton on a restricted search space.

    The three restrictions of seed paper IV-C, applied at every iteration:

    1. each sample moves only in the plane of ``c_{i-1}`` and ``c_i``: 2
       unknowns per sample whatever d (in 2-D no restriction);
    2. only samples that moved in the previous step (by more than
       ``FAST_STEP_THRESHOLD`` of their segment length) and their neighbours
       get a gradient; all others stay put;
    3. a sample whose gradient is below ``FAST_GRADIENT_THRESHOLD`` of the
       largest one is not updated.

    One damped Gauss-Newton descent, without second-order terms, the
    signed stepping stone or coarse-to-fine solving. Measured on LASA: a
    gradient threshold that removes samples while the cost still falls
    freezes the chain's slow global modes (an absolute threshold of 1e-6
    ends at 5-230x the exact cost at the iteration limit; even 1e-8 of the
    largest gradient doubles it on Worm), hence the tiny default. In vectorized form the active set
    does not make an iteration cheaper; the savings are the single descent,
    Gauss-Newton iterations and, for d >= 3, 2 unknowns per sample. The cost
    gap to ``"relaxed"`` is reported by the tests and the benchmark.

    With ``paper_rules=False`` only restriction 1 applies.
    """
    n, d = start.shape
    terms = _reference_terms(reference)
    reduce = d > 2
    k = 2 if reduce else d
    system = _NormalEquations(n, k, free)
    points = _columns(start)
    cost, edges = _cost_and_edges(points, terms, sqrt_mu)
    report = _Report(cost=cost)
    if cost == 0.0 or not free.any():
        report.converged = True
        report.stop = "cost is 0" if cost == 0.0 else "no free sample"
        return start.copy(), report
    active = free.copy()
    damping = _Damping(system.size, system.k)
    fresh = True
    slow = 0
    while report.iterations < max_iterations:
        if fresh:
            lin, g, basis = _gradients(edges, points, terms, sqrt_mu, reduce)
            updated = _to_update(system, g, lin.r, free, active if paper_rules else None)
            if not updated.any():
                report.converged, report.stop = True, "no sample left to update"
                break
            system.set_free(updated)
            band, grad, diag = system.assemble(g, lin.r)
            damping.rescale(diag)
            fresh = False
        report.iterations += 1
        step, predicted = _damped_step(band, grad, damping, system.u, system.work)
        if step is None:
            damping.rejected()
            continue
        move = step.reshape(n, k).T
        if basis is not None:
            move = np.einsum("dkn,kn->dn", basis, move)
        trial = points + move
        trial_cost, trial_edges = _cost_and_edges(trial, terms, sqrt_mu)
        if trial_cost < cost:
            decrease = cost - trial_cost
            damping.accepted(decrease / predicted if predicted > 0 else 0.0)
            points, cost, edges = trial, trial_cost, trial_edges
            fresh = True
            active = _moved_and_neighbours(updated, move, edges)
            relative = decrease / (cost + decrease)
            slow = slow + 1 if relative <= STALL_DECREASE else 0
            if relative <= tolerance or slow >= STALL_ITERATIONS:
                report.converged = True
                report.stop = ("relative decrease at most the tolerance"
                               if relative <= tolerance else "progress stalled")
                break
        else:
            if predicted <= 4.0 * np.finfo(float).eps * cost or damping.value > _MAX_DAMPING:
                report.converged = True
                report.stop = "no step lowers the cost beyond rounding"
                break
            damping.rejected()
    report.cost = cost
    return points.T.copy(), report


def _gradients(edges: _Edges, points: np.ndarray, terms: _Terms, sqrt_mu: float, reduce: bool):
    """``(lin, g, basis)``: eq 21 linearized at ``points`` (d, n), its per-sample
    gradient blocks and, when ``reduce`` (d > 2), the plane bases (restriction
    1) that ``g`` is expressed in (else None)."""
    lin = _linearize(edges, terms, sqrt_mu)
    g, _ = _sample_gradients(lin)
    if not reduce:
        return lin, g, None
    n = points.shape[1]
    basis = _plane_bases(points, terms)
    g = np.stack([_project(g[:, b], basis[:, :, b : b + n - 2]) for b in range(3)], axis=1)
    return lin, g, basis


def _to_update(system: _NormalEquations, g, r, free: np.ndarray,
               active: np.ndarray | None) -> np.ndarray:
    """The samples updated this step: the free ones, and with the paper's rules
    (``active`` given) only those ``active`` whose gradient is not negligible
    (restrictions 2 and 3)."""
    updated = free.copy()
    if active is None:
        return updated
    system.set_free(free)
    _, grad, diag = system.assemble(g, r)
    n, k = system.n, system.k
    score = np.sum(grad.reshape(n, k) ** 2 / np.maximum(diag.reshape(n, k), 1e-300), 1)
    return updated & active & (score > FAST_GRADIENT_THRESHOLD**2 * score.max())


def _moved_and_neighbours(updated: np.ndarray, move: np.ndarray, edges: _Edges) -> np.ndarray:
    """Restriction 2: the samples that moved by more than ``FAST_STEP_THRESHOLD``
    of their segment length, and their neighbours."""
    size = np.sqrt(_dot(move, move))
    moved = updated & (size > FAST_STEP_THRESHOLD * _local_lengths(edges))
    active = moved.copy()
    active[1:] |= moved[:-1]
    active[:-1] |= moved[1:]
    return active


def _project(g: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """Gradients (R, d, m) expressed in per-sample plane bases (d, 2, m): (R, 2, m)."""
    return np.einsum("rdm,dkm->rkm", g, basis)
