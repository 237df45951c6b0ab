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
from laptraj.solvers.qp import Halfspaces, Problem, laplacian_operator, objective, solve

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
    segments (``n`` when ``closed``), signed: negative inside. Both shapes
    are exact in closed form (see :func:`_box_segment_t` for a box).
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
        t = _box_segment_t(p0, e, obstacle.lo, obstacle.hi)
    nearest = p0 + t[:, None] * e
    return obstacle.distance(nearest), nearest, t


def _box_segment_t(p0: np.ndarray, e: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The point ``t`` in [0, 1] of each segment ``p0 + t e`` nearest to the box (deepest inside).

    The signed distance along a segment is convex in ``t``. Outside the box
    its square is piecewise quadratic between the at most ``2 d`` slab
    crossings (each coordinate below, inside or above its slab), so its
    minimum is the smallest of the pieces' minima (each piece's stationary
    point clipped to the piece). A segment that reaches the box has its
    depth there, the smallest of ``2 d`` linear functions (the distances to
    the faces): its maximum is at an end or where two of them cross. Exact,
    with no iteration.
    """
    m, d = p0.shape
    with np.errstate(divide="ignore", invalid="ignore"):
        cross = np.concatenate([(lo - p0) / e, (hi - p0) / e], axis=1)      # (m, 2d)
    cross = np.clip(np.where(np.isfinite(cross), cross, 0.0), 0.0, 1.0)
    knots = np.sort(np.concatenate([np.zeros((m, 1)), cross, np.ones((m, 1))], axis=1))
    left, right = knots[:, :-1], knots[:, 1:]                               # (m, 2d+1)
    x_mid = p0[:, None] + (0.5 * (left + right))[..., None] * e[:, None]   # (m, 2d+1, d)
    bound = np.where(x_mid < lo, lo, np.where(x_mid > hi, hi, x_mid))
    outside = bound != x_mid
    ee = np.where(outside, e[:, None] ** 2, 0.0).sum(axis=-1)
    ge = np.where(outside, (p0[:, None] - bound) * e[:, None], 0.0).sum(axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.clip(np.where(ee > 0, -ge / ee, left), left, right)
    x = p0[:, None] + t[..., None] * e[:, None]
    gap = np.maximum(np.maximum(lo - x, x - hi), 0.0)
    best = np.argmin(np.einsum("mkd,mkd->mk", gap, gap), axis=1)
    t = t[np.arange(m), best]
    reach = np.flatnonzero(~outside.any(axis=-1).all(axis=1))       # a piece inside
    if len(reach):
        # Inside: face distances f_k(t) = alpha_k + beta_k t; ends and crossings.
        q, f = p0[reach], e[reach]
        alpha = np.concatenate([q - lo, hi - q], axis=1)                    # (r, 2d)
        beta = np.concatenate([f, -f], axis=1)
        k1, k2 = np.triu_indices(2 * d, 1)
        with np.errstate(divide="ignore", invalid="ignore"):
            meet = (alpha[:, k1] - alpha[:, k2]) / (beta[:, k2] - beta[:, k1])
        meet = np.clip(np.where(np.isfinite(meet), meet, 0.0), 0.0, 1.0)
        cand = np.concatenate([np.zeros((len(reach), 1)), np.ones((len(reach), 1)), meet], axis=1)
        depth = np.min(alpha[:, None] + cand[..., None] * beta[:, None], axis=-1)
        t[reach] = cand[np.arange(len(reach)), np.argmax(depth, axis=1)]
    return t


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
              closed: bool = False, segments: list | None = None) -> Halfspaces:
    """Half-spaces for the active segments of every obstacle at ``points``.

    Each active segment gives the first-order expansion of its distance to
    the obstacle: ``n . ((1 - t) p_i + t p_{i+1}) >= h(n) + clearance``, with
    ``t`` and ``n`` from the segment's nearest point (the envelope theorem
    makes this the exact linearisation); each end sample gives its own
    tangent half-space. A segment inside the obstacle gets the side of its
    run (see :func:`_sides`) on both end samples. ``segments``: the
    :func:`segment_distances` of every obstacle at ``points``, when known.
    """
    n, d = points.shape
    if segments is None:
        segments = [segment_distances(points, ob, closed) for ob in obstacles]
    idx, other, ts, normals, offsets = [], [], [], [], []
    for ob, segs, found in zip(obstacles, active, segments, strict=True):
        if not len(segs):
            continue
        dist, nearest, t = found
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


class _Iterate:
    """A candidate path with its objective and its segment distances, computed once."""

    def __init__(self, points, value, obstacles, closed):
        self.points, self.value = points, value
        self.segments = [segment_distances(points, ob, closed) for ob in obstacles]
        self.clearance = min(float(found[0].min()) for found in self.segments)


def _extrapolate(value_of, old, new: _Iterate, accept, obstacles, clearance, closed) -> _Iterate:
    """Longer steps along the last one while they stay feasible and lower the objective.

    The tangent half-spaces ignore the curvature of the obstacle, so a
    sample sliding along it advances little per iteration; doubling the
    step while every constraint still holds (``accept``) and the objective
    falls recovers most of that (each accepted point is feasible and lower).
    """
    step = new.points - old
    best = new
    factor = 2.0
    for _ in range(EXTRAPOLATIONS):
        trial = old + factor * step
        trial_value = value_of(trial)
        if trial_value >= best.value:
            break
        candidate = _Iterate(trial, trial_value, obstacles, closed)
        if not (candidate.clearance >= clearance and accept(trial)):
            break
        best = candidate
        factor *= 2.0
    return best


def _linearised_step(problem: Problem, value_of, current, previous, obstacles, clearance: float,
                     active: list, closed: bool, accept, figures: dict):
    """One iteration: widen the active segments, solve the linearised QP, extrapolate.

    ``active`` (the segments of each obstacle linearised so far) grows in
    place; the QP's iterations are added to ``figures``.
    """
    points = current.points
    step = 0.0 if previous is None else float(np.abs(points - previous).max())
    for k, ob in enumerate(obstacles):
        margin = clearance + max(_size(ob), 4.0 * step)
        near = np.flatnonzero(current.segments[k][0] < margin)
        active[k] = np.union1d(active[k], near)
    halfspaces = linearise(points, obstacles, clearance, active, closed, current.segments)
    new, info = solve(problem, halfspaces)
    figures["qp_iterations"] += info["iterations"]
    found = _Iterate(new, value_of(new), obstacles, closed)
    if accept is not None:
        found = _extrapolate(value_of, points, found, accept, obstacles, clearance, closed)
    return found


def solve_with_obstacles(problem: Problem, obstacles, clearance: float, *, closed: bool = False,
                         accept=None, tol: float = TOL, step_tol: float = STEP_TOL,
                         max_iterations: int = MAX_ITERATIONS):
    """Local optimum of the convex problem plus keep-out sets; (points, figures)."""
    operator = laplacian_operator(problem.a, problem.b, problem.rows, problem.closed)

    def value_of(points):
        return objective(problem, points, operator)

    points, info = solve(problem)
    figures = {"scp_iterations": 0, "qp_iterations": info["iterations"],
               "scp_converged": True, "scp_objective_change": 0.0}
    current = _Iterate(points, value_of(points), obstacles, closed)
    if current.clearance >= clearance:
        # The convex optimum is clear: it is the global optimum.
        figures["objective"] = current.value
        return points, figures
    scale = max(float(np.max(np.ptp(problem.reference, axis=0))), 1e-300)
    best = None
    active = [np.zeros(0, np.intp) for _ in obstacles]
    previous = None
    history: list[float] = []
    for iteration in range(1, max_iterations + 1):
        points = current.points
        found = _linearised_step(problem, value_of, current, previous, obstacles, clearance,
                                 active, closed, accept, figures)
        new, value = found.points, found.value
        clear = bool(found.clearance >= clearance * (1 - 1e-12) - 1e-12 * scale)
        moved = float(np.abs(new - points).max())
        edit = max(float(np.abs(new - problem.reference).max()), 1e-300)
        change = abs(history[-1] - value) / max(value, 1e-300) if history else np.inf
        history.append(value)
        previous, current = points, found
        figures.update(scp_iterations=iteration, scp_objective_change=float(change),
                       scp_step=moved / edit, objective=value)
        if clear and (best is None or value <= best[1]):
            best = new, value
        if clear and change <= tol and moved <= step_tol * edit:
            points = new
            break
    else:
        figures["scp_converged"] = False
        if best is None:
            raise SolverError(f"no path clear of every obstacle was found in {max_iterations} "
                              "iterations of the obstacle linearisation")
        points, figures["objective"] = best
    figures["scp_history"] = [float(v) for v in history]
    return points, figures
