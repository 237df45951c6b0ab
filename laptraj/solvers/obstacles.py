"""Keep-out sets by sequential convex programming.

The free space outside an obstacle is not convex. Each iteration
linearises every obstacle at the current iterate, per sample and per
segment near it: a sample keeps to the half-space tangent at its nearest
obstacle point, and a segment's nearest point ``(1 - t) p_i + t p_{i+1}``
to the half-space with the normal ``n`` there, ``n . point >= h(n) +
clearance`` (``h`` the obstacle's support function; by the envelope
theorem this is the exact first-order expansion of the segment's
distance). The convex problem with those half-spaces
(:mod:`laptraj.solvers.qp`) is solved again, followed by longer steps
along the last one while they stay feasible and lower the objective.

The iteration stops when the iterate keeps the clearance for every sample
and segment, the objective changes by less than ``tol`` (relative) and no
sample moves by more than ``step_tol`` times the edit's size: a fixed point
of the linearisation, so a first-order (KKT) point of the original problem.
Tests probe it for local optimality (no feasible small step lowers the
objective). At the iteration limit a clear iterate is kept, with a warning.

A path that runs through an obstacle is pushed out to one side for each
run of consecutive segments inside it: the side the run's samples lie on
relative to the chord through the obstacle, or, when they are centred on it
(a sample at the exact centre of a straight crossing), a fixed side
perpendicular to the chord, so neighbours never split around an obstacle.
"""

from __future__ import annotations

import numpy as np

from laptraj.errors import SolverError
from laptraj.solvers.qp import Halfspaces, Problem, objective, solve

#: Relative objective change, and largest step in units of the edit's size,
#: that count as converged: a little above the noise floor of the inner
#: interior-point solves (about 1e-9 in objective and 1e-6 in steps).
TOL = 1e-8
STEP_TOL = 1e-5
MAX_ITERATIONS = 100
#: Step doublings tried after each iteration.
EXTRAPOLATIONS = 10


def segment_distances(points: np.ndarray, obstacle, closed: bool = False):
    """Distance of each segment to the obstacle and the nearest segment point.

    Returns ``(distance (m,), nearest (m, d), t (m,))`` for the ``m = n - 1``
    segments (``n`` when ``closed``), signed: negative inside.
    """
    p0 = points
    p1 = np.roll(points, -1, axis=0)
    if not closed:
        p0, p1 = p0[:-1], p1[:-1]
    e = p1 - p0
    if obstacle.shape == "sphere":
        ee = np.einsum("ij,ij->i", e, e)
        t = np.clip(np.einsum("ij,ij->i", obstacle.center - p0, e) / np.where(ee > 0, ee, 1.0),
                    0.0, 1.0)
    else:
        t = _golden(lambda tt: _box_distance(p0 + tt[:, None] * e, obstacle), len(e))
    nearest = p0 + t[:, None] * e
    return obstacle.distance(nearest), nearest, t


def _box_distance(x, obstacle):
    below, above = obstacle.lo - x, x - obstacle.hi
    outside = np.linalg.norm(np.maximum(np.maximum(below, above), 0.0), axis=-1)
    depth = np.min(np.minimum(-below, -above), axis=-1)
    return np.where(outside > 0, outside, -np.maximum(depth, 0.0))


def _golden(f, m, iterations: int = 60):
    """Minimiser over [0, 1] of a convex function (vectorised over m segments)."""
    lo, hi = np.zeros(m), np.ones(m)
    r = (np.sqrt(5.0) - 1.0) / 2.0
    x1, x2 = hi - r * (hi - lo), lo + r * (hi - lo)
    f1, f2 = f(x1), f(x2)
    for _ in range(iterations):
        left = f1 <= f2
        hi = np.where(left, x2, hi)
        lo = np.where(left, lo, x1)
        x2n = np.where(left, x1, lo + r * (hi - lo))
        x1n = np.where(left, hi - r * (hi - lo), x2)
        x1, x2 = x1n, x2n
        f1, f2 = f(x1), f(x2)
    t = 0.5 * (lo + hi)
    ends = np.stack([f(np.zeros(m)), f(t), f(np.ones(m))])
    return np.choose(np.argmin(ends, axis=0), [np.zeros(m), t, np.ones(m)])


def _centre(obstacle) -> np.ndarray:
    return obstacle.center if obstacle.shape == "sphere" else 0.5 * (obstacle.lo + obstacle.hi)


def _size(obstacle) -> float:
    if obstacle.shape == "sphere":
        return obstacle.radius
    return 0.5 * float(np.linalg.norm(obstacle.hi - obstacle.lo))


def _perpendicular(e: np.ndarray) -> np.ndarray:
    """A fixed unit vector perpendicular to ``e`` (2-D: ``e`` turned left)."""
    d = len(e)
    norm = np.linalg.norm(e)
    if norm == 0 or d == 1:
        out = np.zeros(d)
        out[0] = 1.0
        return out
    e = e / norm
    if d == 2:
        return np.array([-e[1], e[0]])
    axis = np.eye(d)[int(np.argmin(np.abs(e)))]
    v = axis - (axis @ e) * e
    return v / np.linalg.norm(v)


def linearise(points: np.ndarray, obstacles, clearance: float, active: list[np.ndarray],
              closed: bool = False) -> Halfspaces:
    """Half-spaces for the active segments of every obstacle at ``points``.

    Each active segment gives the first-order expansion of its distance to
    the obstacle: ``n . ((1 - t) p_i + t p_{i+1}) >= h(n) + clearance``, with
    ``t`` and ``n`` from the segment's nearest point (the envelope theorem
    makes this the exact linearisation); each end sample gives its own
    tangent half-space. A segment inside the obstacle gets the side of its
    run (see :func:`_sides`) on both end samples.
    """
    n, d = points.shape
    idx, other, ts, normals, offsets = [], [], [], [], []
    for ob, segs in zip(obstacles, active, strict=True):
        if not len(segs):
            continue
        dist, nearest, t = segment_distances(points, ob, closed)
        dist, nearest, t = dist[segs], nearest[segs], t[segs]
        normal = _normals(nearest, ob)
        inside = (dist <= 0) | (np.linalg.norm(normal, axis=1) == 0)
        if inside.any():
            normal[inside] = _sides(points, segs, inside, ob, n, closed)
            t = np.where(inside, 0.5, t)
        offset = ob.support(normal) + clearance
        ends = np.unique(np.concatenate([segs, (segs + 1) % n]))
        end_normal = _normals(points[ends], ob)
        end_inside = (ob.distance(points[ends]) <= 0) | (np.linalg.norm(end_normal, axis=1) == 0)
        # Samples inside take the side of a segment they end.
        for k in np.flatnonzero(end_inside):
            owner = np.flatnonzero((segs == ends[k]) | ((segs + 1) % n == ends[k]))[0]
            end_normal[k] = normal[owner]
        idx += [segs, ends]
        other += [(segs + 1) % n, ends]
        ts += [t, np.zeros(len(ends))]
        normals += [normal, end_normal]
        offsets += [offset, ob.support(end_normal) + clearance]
    if not idx:
        return Halfspaces(np.zeros(0, np.intp), np.zeros((0, d)), np.zeros(0))
    return Halfspaces(np.concatenate(idx), np.concatenate(normals), np.concatenate(offsets),
                      np.concatenate(other), np.concatenate(ts))


def _normals(x: np.ndarray, ob) -> np.ndarray:
    """Unit vectors from the obstacle's nearest point towards ``x`` (0 at its centre/inside)."""
    toward = x - ob.center if ob.shape == "sphere" else x - np.clip(x, ob.lo, ob.hi)
    length = np.linalg.norm(toward, axis=1)
    ok = length > 1e-12 * max(_size(ob), 1e-300)
    out = np.zeros_like(toward)
    out[ok] = toward[ok] / length[ok, None]
    return out


def _sides(points, segs, inside, ob, n, closed) -> np.ndarray:
    """One push direction per run of consecutive segments inside an obstacle."""
    d = points.shape[1]
    centre = _centre(ob)
    out = np.zeros((int(inside.sum()), d))
    bad = segs[inside]
    runs = np.split(np.arange(len(bad)), np.flatnonzero(np.diff(bad) != 1) + 1)
    for run in runs:
        first, last = bad[run[0]], bad[run[-1]]
        samples = np.arange(first, last + 2) % n
        chord = points[samples[-1]] - points[samples[0]]
        if np.linalg.norm(chord) == 0:
            chord = points[(last + 2) % n] - points[first - 1]
        u = chord / max(np.linalg.norm(chord), 1e-300)
        offsets = points[samples] - centre
        offsets -= np.outer(offsets @ u, u)
        side = offsets.mean(axis=0)
        scale = max(_size(ob), 1e-300)
        if np.linalg.norm(side) <= 1e-9 * scale:
            side = _perpendicular(chord)
        out[run] = side / np.linalg.norm(side)
    return out


def clearances(points: np.ndarray, obstacles, closed: bool = False) -> np.ndarray:
    """Smallest segment (and so sample) distance to each obstacle, shape (k,)."""
    if len(points) == 1:
        return np.array([float(ob.distance(points)[0]) for ob in obstacles])
    return np.array([float(segment_distances(points, ob, closed)[0].min()) for ob in obstacles])


def _extrapolate(problem, old, new, value, accept, obstacles, clearance, closed):
    """Longer steps along the last one while they stay feasible and lower the objective.

    The tangent half-spaces ignore the curvature of the obstacle, so a
    sample sliding along it advances little per iteration; doubling the
    step while every constraint still holds (``accept``) and the objective
    falls recovers most of that (each accepted point is feasible and lower).
    """
    step = new - old
    best, best_value = new, value
    factor = 2.0
    for _ in range(EXTRAPOLATIONS):
        trial = old + factor * step
        if not (np.all(clearances(trial, obstacles, closed) >= clearance) and accept(trial)):
            break
        trial_value = objective(problem, trial)
        if trial_value >= best_value:
            break
        best, best_value = trial, trial_value
        factor *= 2.0
    return best, best_value


def solve_with_obstacles(problem: Problem, obstacles, clearance: float, *, closed: bool = False,
                         accept=None, tol: float = TOL, step_tol: float = STEP_TOL,
                         max_iterations: int = MAX_ITERATIONS):
    """Local optimum of the convex problem plus keep-out sets; (points, figures)."""
    points, info = solve(problem)
    figures = {"scp_iterations": 0, "qp_iterations": info["iterations"],
               "scp_converged": True, "scp_objective_change": 0.0}
    gaps = clearances(points, obstacles, closed) - clearance
    if np.all(gaps >= 0):
        # The convex optimum is clear: it is the global optimum.
        figures["objective"] = objective(problem, points)
        return points, figures
    scale = max(float(np.max(np.ptp(problem.reference, axis=0))), 1e-300)
    best = None
    active = [np.zeros(0, np.intp) for _ in obstacles]
    previous = None
    history: list[float] = []
    for iteration in range(1, max_iterations + 1):
        step = 0.0 if previous is None else float(np.abs(points - previous).max())
        for k, ob in enumerate(obstacles):
            dist = segment_distances(points, ob, closed)[0]
            margin = clearance + max(_size(ob), 4.0 * step)
            near = np.flatnonzero(dist < margin)
            active[k] = np.union1d(active[k], near)
        halfspaces = linearise(points, obstacles, clearance, active, closed)
        new, info = solve(problem, halfspaces)
        figures["qp_iterations"] += info["iterations"]
        value = objective(problem, new)
        if accept is not None:
            new, value = _extrapolate(problem, points, new, value, accept, obstacles, clearance,
                                      closed)
        clear = bool(np.all(clearances(new, obstacles, closed) >= clearance * (1 - 1e-12)
                            - 1e-12 * scale))
        moved = float(np.abs(new - points).max())
        edit = max(float(np.abs(new - problem.reference).max()), 1e-300)
        change = abs(history[-1] - value) / max(value, 1e-300) if history else np.inf
        history.append(value)
        previous, points = points, new
        figures.update(scp_iterations=iteration, scp_objective_change=float(change),
                       scp_step=moved / edit, objective=value)
        if clear and (best is None or value <= best[1]):
            best = points, value
        if clear and change <= tol and moved <= step_tol * edit:
            break
    else:
        figures["scp_converged"] = False
        if best is None:
            raise SolverError(f"no path clear of every obstacle was found in {max_iterations} "
                              "iterations of the obstacle linearisation")
        points, figures["objective"] = best
    figures["scp_history"] = [float(v) for v in history]
    return points, figures
