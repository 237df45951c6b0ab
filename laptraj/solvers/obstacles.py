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

The tangent half-spaces ignore the obstacles' curvature, so the plain
iteration converges only linearly (a sample sliding around an obstacle
advances by a fixed fraction of its remaining way per iteration). The
point where the obstacles are linearised next is therefore extrapolated
from the last iterations (Anderson acceleration of the fixed-point map,
see :class:`_Accelerator`): on the constraints benchmark's edits it takes
11 iterations instead of 15 (2-D) and 20 (3-D). Every iterate is still the
solution of a QP with valid half-spaces, and segment distances are
measured exactly only for the segments whose bounding box comes near an
obstacle (:func:`segment_distances` with ``within``).

The iteration stops when the iterate keeps the clearance for every sample
and segment, the objective changes by less than ``tol`` (relative) and no
sample of it is more than ``step_tol`` times the edit's size from the point
it was linearised at: a fixed point of the linearisation, so a first-order
(KKT) point of the original problem.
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

from laptraj._validate import unique_sorted
from laptraj.errors import SolverError
from laptraj.solvers.qp import Halfspaces, Problem, laplacian_operator, objective, solve_laplacian

#: Relative objective change, and largest step in units of the edit's size,
#: that count as converged: a little above the noise floor of the inner
#: interior-point solves (about 1e-9 in objective and 1e-6 in steps).
TOL = 1e-8
STEP_TOL = 1e-5
MAX_ITERATIONS = 100
#: Step doublings tried after each iteration.
EXTRAPOLATIONS = 10
#: Segments linearised: those within the clearance plus this fraction of
#: the obstacle's size (or four times the last step, when larger).
MARGIN = 0.25
#: Earlier iterations combined by the acceleration of the linearisation point.
MEMORY = 2
#: The accelerated point's largest distance from the plain one, in units of
#: the plain iteration's last step.
REACH = 1.0


def segment_distances(points: np.ndarray, obstacle, closed: bool = False,
                      within: float | None = None):
    """Distance of each segment to the obstacle and the nearest segment point.

    Returns ``(distance (m,), nearest (m, d), t (m,))`` for the ``m = n - 1``
    segments (``n`` when ``closed``), signed: negative inside. Both shapes
    are exact in closed form (see :func:`_box_segment_t` for a box).

    ``within``: only the segments that may come as close as this are
    measured exactly; every other one gets a lower bound of its distance
    (above ``within``: the distance from its bounding box, see
    :func:`_segment_bounds`), its first sample as nearest point and ``t =
    0``.
    """
    p0, p1 = _segment_ends(points, closed)
    if within is None:
        return _exact_segments(p0, p1, obstacle)
    return _segments_within(p0, p1, None, obstacle, within)


def _segment_ends(points: np.ndarray, closed: bool):
    """The segments' first and second samples ``(p0, p1)`` (views when open)."""
    if closed:
        return points, np.roll(points, -1, axis=0)
    return points[:-1], points[1:]


def _segments_within(p0, p1, box, obstacle, within: float):
    """:func:`segment_distances` with ``within``; ``box``: the segments' bounding boxes
    ``(lo, hi)`` when known."""
    dist = _segment_bounds(p0, p1, obstacle, box)
    near = np.flatnonzero(dist <= within)
    nearest, t = p0.copy(), np.zeros(len(p0))
    if len(near):
        dist[near], nearest[near], t[near] = _exact_segments(p0[near], p1[near], obstacle)
    return dist, nearest, t


def _exact_segments(p0: np.ndarray, p1: np.ndarray, obstacle):
    """:func:`segment_distances` of the segments ``p0 -> p1``, every one exactly."""
    e = p1 - p0
    if obstacle.shape == "sphere":
        ee = np.einsum("ij,ij->i", e, e)
        t = _clamp(np.einsum("ij,ij->i", obstacle.center - p0, e) / np.where(ee > 0, ee, 1.0),
                   0.0, 1.0)
    else:
        t = _box_segment_t(p0, e, obstacle.lo, obstacle.hi)
    nearest = p0 + t[:, None] * e
    return obstacle.distance(nearest), nearest, t


def _clamp(x, lo, hi):
    """``np.clip(x, lo, hi)`` for ``lo <= hi`` (two ufuncs, without clip's Python wrapper)."""
    return np.minimum(np.maximum(x, lo), hi)


def _segment_bounds(p0: np.ndarray, p1: np.ndarray, obstacle, box=None) -> np.ndarray:
    """A lower bound of each segment's distance: its bounding box's distance.

    The segment lies in the box spanned by its ends, so it is no closer than
    that box: to a sphere, the centre's distance from the box less the
    radius; to a box, the gap between the two boxes.
    """
    lo, hi = (np.minimum(p0, p1), np.maximum(p0, p1)) if box is None else box
    if obstacle.shape == "sphere":
        gap = np.maximum(np.maximum(lo - obstacle.center, obstacle.center - hi), 0.0)
        return np.sqrt(np.einsum("ij,ij->i", gap, gap)) - obstacle.radius
    gap = np.maximum(np.maximum(lo - obstacle.hi, obstacle.lo - hi), 0.0)
    return np.sqrt(np.einsum("ij,ij->i", gap, gap))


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
    cross = _clamp(np.where(np.isfinite(cross), cross, 0.0), 0.0, 1.0)
    knots = np.sort(np.concatenate([np.zeros((m, 1)), cross, np.ones((m, 1))], axis=1))
    left, right = knots[:, :-1], knots[:, 1:]                               # (m, 2d+1)
    x_mid = p0[:, None] + (0.5 * (left + right))[..., None] * e[:, None]   # (m, 2d+1, d)
    bound = np.where(x_mid < lo, lo, np.where(x_mid > hi, hi, x_mid))
    outside = bound != x_mid
    ee = np.where(outside, e[:, None] ** 2, 0.0).sum(axis=-1)
    ge = np.where(outside, (p0[:, None] - bound) * e[:, None], 0.0).sum(axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = _clamp(np.where(ee > 0, -ge / ee, left), left, right)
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
        meet = _clamp(np.where(np.isfinite(meet), meet, 0.0), 0.0, 1.0)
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
        ends = unique_sorted(np.concatenate([segs, (segs + 1) % n]))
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
    toward = x - ob.center if ob.shape == "sphere" else x - _clamp(x, ob.lo, ob.hi)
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
    """A candidate path with its objective and its segment distances.

    The distances of obstacle ``k`` are exact for the segments within
    ``reach[k]`` of it (a lower bound for the others, see
    :func:`segment_distances`), and so is ``clearance`` when it is below
    every reach; :meth:`widen` measures further when needed.
    """

    def __init__(self, points, value, obstacles, closed, reach: list[float]):
        self.points, self.value = points, value
        self._obstacles = obstacles
        self._ends = _segment_ends(points, closed)
        p0, p1 = self._ends
        self._box = np.minimum(p0, p1), np.maximum(p0, p1)
        self.reach = list(reach)
        self.segments = [_segments_within(p0, p1, self._box, ob, r)
                         for ob, r in zip(obstacles, reach, strict=True)]
        self.clearance = min(float(found[0].min()) for found in self.segments)

    def widen(self, k: int, reach: float) -> None:
        """Exact distances to obstacle ``k`` for every segment within ``reach``."""
        if reach > self.reach[k]:
            p0, p1 = self._ends
            self.segments[k] = _segments_within(p0, p1, self._box, self._obstacles[k], reach)
            self.reach[k] = reach


class _Loop:
    """What every iteration shares: the problem, the obstacles and the feasibility test."""

    def __init__(self, problem: Problem, obstacles, clearance: float, closed: bool, accept):
        self.problem, self.obstacles = problem, obstacles
        self.clearance, self.closed, self.accept = clearance, closed, accept
        self.operator = laplacian_operator(problem.a, problem.b, problem.rows, problem.closed)
        self.active = [np.zeros(0, np.intp) for _ in obstacles]
        self.qp_iterations = 0
        self.solvers: dict[str, int] = {}
        self.warm = None

    def solve(self, halfspaces=None):
        """The QP with these half-spaces, warm-started from the last working set."""
        points, info = solve_laplacian(self.problem, halfspaces, self.warm)
        self.warm = info["working"]
        self.qp_iterations += info["iterations"]
        self.solvers[info["solver"]] = self.solvers.get(info["solver"], 0) + 1
        return points

    def margins(self, step: float) -> list[float]:
        """How near a segment must come to an obstacle to be linearised, after ``step``."""
        return [self.clearance + max(MARGIN * _size(ob), 4.0 * step) for ob in self.obstacles]

    def iterate(self, points, reach: list[float], value=None) -> _Iterate:
        if value is None:
            value = objective(self.problem, points, self.operator)
        return _Iterate(points, value, self.obstacles, self.closed, reach)

    def extrapolate(self, old, new: _Iterate) -> _Iterate:
        """Longer steps along the last one while they stay feasible and lower the objective.

        The tangent half-spaces ignore the curvature of the obstacle, so a
        sample sliding along it advances little per iteration; doubling the
        step while every constraint still holds (``accept``) and the
        objective falls recovers part of that (each accepted point is
        feasible and lower).
        """
        step = new.points - old
        best = new
        factor = 2.0
        for _ in range(EXTRAPOLATIONS):
            trial = old + factor * step
            trial_value = objective(self.problem, trial, self.operator)
            if trial_value >= best.value:
                break
            candidate = self.iterate(trial, best.reach, trial_value)
            if not (candidate.clearance >= self.clearance and self.accept(trial)):
                break
            best = candidate
            factor *= 2.0
        return best

    def step(self, at: _Iterate, step: float) -> _Iterate:
        """Linearise at ``at`` (widening the active segments), solve the QP, extrapolate.

        An active segment beyond ``at``'s reach (from an earlier iterate) is
        linearised at its first sample: a valid half-space, inactive there.
        """
        for k, margin in enumerate(self.margins(step)):
            at.widen(k, margin)
            near = np.flatnonzero(at.segments[k][0] < margin)
            self.active[k] = unique_sorted(np.concatenate([self.active[k], near]))
        halfspaces = linearise(at.points, self.obstacles, self.clearance, self.active,
                               self.closed, at.segments)
        new = self.solve(halfspaces)
        found = self.iterate(new, [self.clearance] * len(self.obstacles))
        if self.accept is not None:
            found = self.extrapolate(at.points, found)
        return found


class _Accelerator:
    """Anderson acceleration of the fixed-point map "linearise at z, solve".

    The map's fixed points are the first-order points of the problem; its
    iterates converge linearly (the tangent half-spaces ignore the
    obstacles' curvature). From the last ``MEMORY`` pairs ``(z, G(z))`` the
    next linearisation point is the combination of the ``G(z)`` whose
    residuals ``G(z) - z`` combine to the smallest one. The point is only
    where the obstacles are linearised next: every iterate kept is still a
    QP solution, so it keeps the guarantees of a plain iteration.
    """

    def __init__(self, memory: int):
        self.memory = memory
        self.z: list[np.ndarray] = []
        self.g: list[np.ndarray] = []
        self.residual = np.inf

    def next(self, z: np.ndarray, g: np.ndarray) -> np.ndarray:
        residual = float(np.abs(g - z).max())
        if self.z and residual > self.residual:
            # The residual grew (the contacts changed): start again from here.
            self.restart()
        self.residual = residual
        self.z.append(z.ravel())
        self.g.append(g.ravel())
        if len(self.z) > self.memory + 1:
            del self.z[0], self.g[0]
        if len(self.z) < 2 or self.memory == 0:
            return g
        F = np.array(self.g) - np.array(self.z)              # residuals, oldest first
        dF = np.diff(F, axis=0).T
        dG = np.diff(np.array(self.g), axis=0).T
        gamma, *_ = np.linalg.lstsq(dF, F[-1], rcond=1e-10)
        return (g.ravel() - dG @ gamma).reshape(g.shape)

    def restart(self) -> None:
        self.z.clear()
        self.g.clear()


def _linearisation_point(loop: _Loop, accelerator, at: _Iterate, found: _Iterate) -> _Iterate:
    """Where to linearise next: the accelerated point, pulled back while it is unsafe.

    The accelerated point is kept within ``REACH`` plain steps of ``found``
    (the plain iteration's point). One with a segment inside an obstacle, or
    whose nearest obstacle point is on the other side of an active segment
    than at the last linearisation point ``at``, could push the path out on
    another side: it is moved back towards ``found``.
    """
    if accelerator is None:
        return found
    target = accelerator.next(at.points, found.points)
    plain = float(np.abs(found.points - at.points).max())
    reach = loop.margins(plain)
    jump = float(np.abs(target - found.points).max())
    theta = min(1.0, REACH * plain / jump) if jump > 0 else 1.0
    for _ in range(4):
        candidate = loop.iterate(found.points + theta * (target - found.points), reach)
        if candidate.clearance > 0 and _same_sides(loop, at, candidate):
            return candidate
        theta *= 0.5
    accelerator.restart()
    return found


def _same_sides(loop: _Loop, a: _Iterate, b: _Iterate) -> bool:
    """Whether every active segment sees each obstacle on the same side at ``a`` and ``b``.

    (A segment beyond the reach is represented by its first sample.)
    """
    for k, ob in enumerate(loop.obstacles):
        segs = loop.active[k]
        if not len(segs):
            continue
        na, nb = _normals(a.segments[k][1][segs], ob), _normals(b.segments[k][1][segs], ob)
        if np.any(np.einsum("ij,ij->i", na, nb) < 0):
            return False
    return True


def solve_with_obstacles(problem: Problem, obstacles, clearance: float, *, closed: bool = False,
                         accept=None, tol: float = TOL, step_tol: float = STEP_TOL,
                         max_iterations: int = MAX_ITERATIONS, memory: int | None = None):
    """Local optimum of the convex problem plus keep-out sets; (points, figures).

    ``memory``: how many earlier iterations the acceleration combines (0:
    none; default ``MEMORY``). Runs on one BLAS thread (the QPs' and the
    distances' products are thin: a threaded OpenBLAS only wakes its workers,
    see :mod:`laptraj.solvers.blas_threads`).
    """
    from laptraj.solvers.blas_threads import one_blas_thread

    with one_blas_thread():
        return _solve_with_obstacles(problem, obstacles, clearance, closed, accept, tol,
                                     step_tol, max_iterations,
                                     MEMORY if memory is None else memory)


def _solve_with_obstacles(problem, obstacles, clearance, closed, accept, tol, step_tol,
                          max_iterations, memory):
    loop = _Loop(problem, obstacles, clearance, closed, accept)
    points = loop.solve()
    figures: dict = {"scp_iterations": 0, "scp_converged": True, "scp_objective_change": 0.0}
    current = loop.iterate(points, loop.margins(0.0))
    if current.clearance >= clearance:
        # The convex optimum is clear: it is the global optimum.
        figures.update(objective=current.value, qp_iterations=loop.qp_iterations,
                       qp_solvers=dict(loop.solvers))
        return points, figures
    scale = max(float(np.max(np.ptp(problem.reference, axis=0))), 1e-300)
    accelerator = _Accelerator(memory) if memory else None
    best = None
    history: list[float] = []
    at, step = current, 0.0
    for iteration in range(1, max_iterations + 1):
        found = loop.step(at, step)
        new, value = found.points, found.value
        clear = bool(found.clearance >= clearance * (1 - 1e-12) - 1e-12 * scale)
        step = float(np.abs(new - at.points).max())
        edit = max(float(np.abs(new - problem.reference).max()), 1e-300)
        change = abs(history[-1] - value) / max(value, 1e-300) if history else np.inf
        history.append(value)
        figures.update(scp_iterations=iteration, scp_objective_change=float(change),
                       scp_step=step / edit, objective=value)
        if clear and (best is None or value <= best[1]):
            best = new, value
        if clear and change <= tol and step <= step_tol * edit:
            points = new
            break
        at = _linearisation_point(loop, accelerator, at, found)
    else:
        figures["scp_converged"] = False
        if best is None:
            raise SolverError(f"no path clear of every obstacle was found in {max_iterations} "
                              "iterations of the obstacle linearisation")
        points, figures["objective"] = best
    figures["qp_iterations"] = loop.qp_iterations
    figures["qp_solvers"] = dict(loop.solvers)
    figures["scp_history"] = [float(v) for v in history]
    return points, figures
