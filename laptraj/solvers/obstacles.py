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
see :class:`_Accelerator`), or, once the last QP's contacts are known,
it is their Newton (SQP) point, with the obstacles' curvature
(:mod:`laptraj.solvers.obstacle_newton`), which converges quadratically
where the contacts have settled: on the constraints benchmark's edits 6
iterations (2-D) and 9 (3-D) instead of 11 with Anderson's point only
and 15 and 20 with neither. Every iterate is still the solution of a QP
with valid half-spaces, and segment distances are measured exactly only
for the segments whose bounding box comes near an obstacle
(:func:`segment_distances` with ``within``). Each QP starts from the last
one's working set with every obstacle contact slid to its nearest segment
at the new linearisation point (:meth:`_Loop.slid`).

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
from laptraj.errors import ConstraintError, SolverError
from laptraj.solvers.obstacle_field import FEW, _clamp
from laptraj.solvers.qp import Halfspaces, Problem, laplacian_operator, objective, solve_laplacian

#: Relative objective change, and largest step in units of the edit's size,
#: that count as converged: a little above the noise floor of the inner
#: interior-point solves (about 1e-9 in objective and 1e-6 in steps).
TOL = 1e-8
STEP_TOL = 1e-5
MAX_ITERATIONS = 100
#: The iteration limit's multiple from a path routed around the obstacles that pinch
#: the size homotopy (:mod:`laptraj.solvers.obstacle_route`).
ROUTED_ITERATIONS = 4
#: Step doublings tried after each iteration.
EXTRAPOLATIONS = 10
#: Segments linearised: those within the clearance plus this fraction of
#: the obstacle's size (or four times the last step, when larger).
MARGIN = 0.25
#: Depth (in units of the smallest obstacle's size) of a point the loop may
#: linearise at when it started from a clear path.
SHALLOW = 1e-3
#: Earlier iterations combined by the acceleration of the linearisation point.
MEMORY = 2
#: The accelerated point's largest distance from the plain one, in units of
#: the plain iteration's last step.
REACH = 1.0
#: Whether the next linearisation point is the contacts' Newton point when it is near.
NEWTON = True
#: Segments either side of a working contact's own that its row may slide to between
#: iterations (:meth:`_Loop.slid`).
SLIDE = 12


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
    if obstacle.shape == "sphere":  # (obstacle.distance's sums, without its wrappers)
        off = nearest - obstacle.center
        return np.sqrt(np.add.reduce(off * off, axis=1)) - obstacle.radius, nearest, t
    return obstacle.distance(nearest), nearest, t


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

    ``lo``/``hi``: one box (d,) or one per segment (m, d).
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
    one = np.ndim(lo) == 1  # one box (d,), broadcast against every row; else one per row
    lo3, hi3 = (lo, hi) if one else (lo[:, None], hi[:, None])
    with np.errstate(divide="ignore", invalid="ignore"):
        cross = np.concatenate([(lo - p0) / e, (hi - p0) / e], axis=1)      # (m, 2d)
    cross = _clamp(np.where(np.isfinite(cross), cross, 0.0), 0.0, 1.0)
    knots = np.sort(np.concatenate([np.zeros((m, 1)), cross, np.ones((m, 1))], axis=1))
    left, right = knots[:, :-1], knots[:, 1:]                               # (m, 2d+1)
    x_mid = p0[:, None] + (0.5 * (left + right))[..., None] * e[:, None]   # (m, 2d+1, d)
    bound = np.where(x_mid < lo3, lo3, np.where(x_mid > hi3, hi3, x_mid))
    outside = bound != x_mid
    ee = np.where(outside, e[:, None] ** 2, 0.0).sum(axis=-1)
    ge = np.where(outside, (p0[:, None] - bound) * e[:, None], 0.0).sum(axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = _clamp(np.where(ee > 0, -ge / ee, left), left, right)
    x = p0[:, None] + t[..., None] * e[:, None]
    gap = np.maximum(np.maximum(lo3 - x, x - hi3), 0.0)
    best = np.argmin(np.einsum("mkd,mkd->mk", gap, gap), axis=1)
    t = t[np.arange(m), best]
    reach = np.flatnonzero(~outside.any(axis=-1).all(axis=1))       # a piece inside
    if len(reach):
        # Inside: face distances f_k(t) = alpha_k + beta_k t; ends and crossings.
        q, f = p0[reach], e[reach]
        alpha = np.concatenate([q - (lo if one else lo[reach]),
                                (hi if one else hi[reach]) - q], axis=1)  # (r, 2d)
        beta = np.concatenate([f, -f], axis=1)
        k1, k2 = _pairs_of(2 * d)
        with np.errstate(divide="ignore", invalid="ignore"):
            meet = (alpha[:, k1] - alpha[:, k2]) / (beta[:, k2] - beta[:, k1])
        meet = _clamp(np.where(np.isfinite(meet), meet, 0.0), 0.0, 1.0)
        cand = np.concatenate([np.zeros((len(reach), 1)), np.ones((len(reach), 1)), meet], axis=1)
        depth = np.min(alpha[:, None] + cand[..., None] * beta[:, None], axis=-1)
        t[reach] = cand[np.arange(len(reach)), np.argmax(depth, axis=1)]
    return t


_PAIRS: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _pairs_of(k: int) -> tuple[np.ndarray, np.ndarray]:
    """``np.triu_indices(k, 1)``, computed once per ``k``."""
    found = _PAIRS.get(k)
    if found is None:
        found = _PAIRS[k] = np.triu_indices(k, 1)
    return found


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
    ``active[k]``: the (sorted, distinct) active segments of obstacle ``k``.
    """
    from laptraj.solvers.obstacle_field import field_of

    field = field_of(obstacles)
    n = len(points)
    m = n if closed else n - 1
    seg = np.concatenate([np.asarray(a, np.intp) for a in active]) if len(active) else \
        np.zeros(0, np.intp)
    ob = np.repeat(np.arange(len(active)), [len(a) for a in active])
    if segments is None:
        p0, p1 = _segment_ends(points, closed)
        dist, nearest, t = field.exact(p0[seg], p1[seg], ob)
    else:
        known = [(segments[k][0][a], segments[k][1][a], segments[k][2][a])
                 for k, a in enumerate(active) if len(a)]
        dist, nearest, t = (np.concatenate(part) for part in zip(*known, strict=True)) \
            if known else (np.zeros(0), np.zeros((0, points.shape[1])), np.zeros(0))
    codes = ob.astype(np.int64) * max(m, 1) + seg
    order = np.argsort(codes, kind="stable")
    return _linearise_pairs(points, field, clearance, codes[order],
                            (dist[order], nearest[order], t[order]), closed)


def _linearise_pairs(points, field, clearance: float, codes: np.ndarray, found,
                     closed: bool, shallow: bool = False, keep: dict | None = None) -> Halfspaces:
    """:func:`linearise` of the active pairs ``codes`` (obstacle * m + segment, sorted)
    with their ``found = (distance, nearest point, t)``; the rows obstacle by obstacle,
    each one's segment rows then its sample rows (as :func:`linearise` orders them).

    ``shallow``: a segment less than half a radius inside a sphere keeps the
    exact expansion at its nearest point (the signed distance is smooth
    there) instead of its run's side, so the iteration near a fixed point
    that grazes a sphere does not switch between two linearisations.
    ``keep``: receives the obstacles' normals at the pairs' nearest points
    (``keep["normals"]``, before any side is chosen).
    """
    n, d = points.shape
    if not len(codes):
        return Halfspaces(np.zeros(0, np.intp), np.zeros((0, d)), np.zeros(0))
    m = n if closed else n - 1
    ob, seg = (part.astype(np.intp) for part in np.divmod(codes, m))
    dist, nearest, t = found
    # the end samples of the pairs: their normals in the same pass as the nearest points'
    # (each row's own: the same values as two passes)
    ends = unique_sorted(np.concatenate([ob * n + seg, ob * n + (seg + 1) % n]))
    e_ob, e_at = (part.astype(np.intp) for part in np.divmod(ends, n))
    at_ends = points[e_at]
    both = field.normals(np.concatenate([nearest, at_ends]), np.concatenate([ob, e_ob]))
    normal, end_normal = both[:len(ob)], both[len(ob):]
    if keep is not None:
        keep["normals"] = normal.copy()
    deep = dist <= 0
    if shallow:
        deep &= ~field.sphere[ob] | (dist <= -0.5 * field.size[ob])
    inside = deep | ~normal.any(axis=1)
    chosen = np.zeros(len(codes), dtype=bool)
    if inside.any():
        chosen = _cluster_sides(points, field, clearance, seg, ob, inside, normal)
        single = inside & ~chosen
        if single.any():
            normal[single] = _sides(points, seg[single], ob[single], field, n)
        t = np.where(inside | chosen, 0.5, t)
    offset = field.support(normal, ob) + clearance
    end_inside = (field.distance(at_ends, e_ob) <= 0) | ~end_normal.any(axis=1)
    if end_inside.any() or chosen.any():
        # Samples inside take the side of the first active segment they end
        # (as do the ends of a crossing of a cluster, see _cluster_sides).
        owners = _owners(codes, e_ob, e_at, n, m)
        take = end_inside | chosen[owners]
        end_normal[take] = normal[owners[take]]
    order = np.argsort(np.concatenate([ob, e_ob]), kind="stable")
    if keep is not None:
        keep["obstacles"] = np.concatenate([ob, e_ob])[order]
    return Halfspaces(np.concatenate([seg, e_at])[order],
                      np.concatenate([normal, end_normal])[order],
                      np.concatenate([offset, field.support(end_normal, e_ob) + clearance])[order],
                      np.concatenate([(seg + 1) % n, e_at])[order],
                      np.concatenate([t, np.zeros(len(e_at))])[order])


def _owners(codes, ob, at, n: int, m: int) -> np.ndarray:
    """For samples ``at`` of obstacles ``ob``: the row (in ``codes``) of the first active
    segment of that obstacle that ends at the sample (its segment ``at - 1`` or ``at``)."""
    before, after = (at - 1) % n, at
    out = np.zeros(len(at), np.intp)
    best = np.full(len(at), n + 1)
    for s in (before, after):
        c = ob.astype(np.int64) * m + s
        pos = np.minimum(np.searchsorted(codes, c), len(codes) - 1)
        hit = (s < m) & (codes[pos] == c) & (s < best)
        out[hit], best[hit] = pos[hit], s[hit]
    return out


def _cluster_sides(points, field, clearance: float, seg, ob, inside, normal) -> np.ndarray:
    """One side per crossing of a cluster of obstacles too close to pass between.

    Obstacles whose bodies come within ``2 clearance`` plus a quarter of the
    smaller one's size of each other form a cluster (see
    :meth:`~laptraj.solvers.obstacle_field.Field.clusters`). Per obstacle,
    the side of a run inside it would depend on that obstacle's centre, so
    two overlapping obstacles could push the same samples to opposite sides
    (a wedge of half-spaces far from the path, or none at all). Instead
    every run of consecutive segments inside a cluster of two or more gets
    one push direction (:func:`_side`, from the centres of the obstacles
    it is inside), and every active pair of the run's segments with any
    obstacle of the cluster takes it: their half-spaces are parallel, so
    always jointly feasible. Sets ``normal`` of those pairs; returns them.
    """
    chosen = np.zeros(len(seg), dtype=bool)
    label, size = field.clusters(unique_sorted(ob[inside]), ob, clearance)
    multi = inside & (size[ob] > 1)
    if not multi.any():
        return chosen
    lab, bad = label[ob[multi]], seg[multi]
    order = np.lexsort((bad, lab))
    lab, bad, obs = lab[order], bad[order], ob[multi][order]
    uniq = np.concatenate([[True], (np.diff(bad) != 0) | (np.diff(lab) != 0)])
    breaks = np.flatnonzero((np.diff(bad[uniq]) != 1) | (np.diff(lab[uniq]) != 0)) + 1
    rows = np.flatnonzero(uniq)
    n = len(points)
    for run in np.split(np.arange(len(rows)), breaks):
        first, last = bad[rows[run[0]]], bad[rows[run[-1]]]
        members = obs[(lab == lab[rows[run[0]]]) & (bad >= first) & (bad <= last)]
        centre = field.centre[members].mean(axis=0)
        side = _side(points, first, last, centre, float(field.size[members].max()), n)
        take = (label[ob] == lab[rows[run[0]]]) & (seg >= first) & (seg <= last)
        normal[take] = side
        chosen |= take
    return chosen


def _side(points, first: int, last: int, centre, scale: float, n: int) -> np.ndarray:
    """The push direction of the run of segments ``first .. last`` around ``centre``:
    the mean offset of its samples from ``centre`` across its chord, or a fixed
    perpendicular of the chord when that vanishes (samples centred on it)."""
    samples = np.arange(first, last + 2) % n
    chord = points[samples[-1]] - points[samples[0]]
    if np.linalg.norm(chord) == 0:
        chord = points[(last + 2) % n] - points[first - 1]
    u = chord / max(np.linalg.norm(chord), 1e-300)
    offsets = points[samples] - centre
    offsets -= np.outer(offsets @ u, u)
    side = offsets.mean(axis=0)
    if np.linalg.norm(side) <= 1e-9 * max(scale, 1e-300):
        side = _perpendicular(chord)
    return side / np.linalg.norm(side)


def _sides(points, seg, ob, field, n) -> np.ndarray:
    """One push direction per run of consecutive segments inside one obstacle
    (``seg``/``ob``: the pairs inside, sorted by obstacle then segment)."""
    d = points.shape[1]
    out = np.zeros((len(seg), d))
    breaks = np.flatnonzero((np.diff(seg) != 1) | (np.diff(ob) != 0)) + 1
    for run in np.split(np.arange(len(seg)), breaks):
        first, last, k = seg[run[0]], seg[run[-1]], ob[run[0]]
        out[run] = _side(points, first, last, field.centre[k], float(field.size[k]), n)
    return out


def clearances(points: np.ndarray, obstacles, closed: bool = False) -> np.ndarray:
    """Smallest segment (and so sample) distance to each obstacle, shape (k,)."""
    if len(points) == 1:
        return np.array([float(ob.distance(points)[0]) for ob in obstacles])
    return np.array([float(segment_distances(points, ob, closed)[0].min()) for ob in obstacles])


def closest(points: np.ndarray, obstacles, closed: bool = False, within: float = 0.0,
            start: float = 0.0):
    """The obstacles nearest to the path, exactly, without measuring every pair.

    Returns ``(obstacle, distance, segment)`` (sorted by obstacle) for every
    obstacle whose smallest segment distance is within ``within`` of the
    smallest of all (``segment``: the first segment at that distance; with one
    sample, its distance and segment 0). The pairs are found within a reach
    that starts at ``start`` (with few obstacles, at least the smallest lower
    bound of any pair; with many, a thousandth of the scene) and doubles
    until a pair is inside it; the smallest exact distance found is then a
    reach that holds the nearest obstacle. So only the pairs near the path
    are measured.
    """
    from laptraj.solvers.obstacle_field import field_of

    field = field_of(obstacles)
    points = np.asarray(points, dtype=float)
    if len(points) == 1:
        dist = field.distance(np.repeat(points, field.k, axis=0), np.arange(field.k))
        keep = np.flatnonzero(dist <= dist.min() + within)
        return keep, dist[keep], np.zeros(len(keep), np.intp)
    p0, p1 = _segment_ends(points, closed)
    lo, hi = np.minimum(p0, p1), np.maximum(p0, p1)
    scene = max(float(np.max(np.maximum(hi.max(axis=0), field.hi.max(axis=0))
                             - np.minimum(lo.min(axis=0), field.lo.min(axis=0)))), 1e-300)
    if field.k <= FEW:
        reach = max(start, float(field.pairs(lo, hi, np.full(field.k, np.inf))[2].min()))
    else:
        reach = max(start, 1e-3 * scene)
    while True:
        if not np.isfinite(reach):
            # (coordinates beyond measure: every pair, its distance as it comes out)
            seg, ob, _ = field._each(lo, hi, np.full(field.k, np.inf))
        else:
            seg, ob, _ = field.pairs(lo, hi, np.full(field.k, reach))
        dist = field.exact(p0[seg], p1[seg], ob)[0] if len(seg) else np.zeros(0)
        best = float(dist.min()) if len(dist) else np.inf
        if best + within <= reach or not np.isfinite(reach):
            break
        reach = best + within if np.isfinite(best) else 2.0 * reach
    keep = (dist <= best + within) | ~np.isfinite(best)
    seg, ob, dist = seg[keep], ob[keep], dist[keep]
    order = np.lexsort((seg, dist, ob))
    first = order[np.concatenate([[True], np.diff(ob[order]) != 0])]
    return ob[first], dist[first], seg[first]


class _Iterate:
    """A candidate path with its objective and its segments near the obstacles.

    The pairs (segment, obstacle) within ``reach[k]`` of obstacle ``k`` (by
    the segments' bounding boxes) are measured exactly: ``codes`` (obstacle *
    m + segment, sorted), ``dist``, ``nearest``, ``t``. Every other pair is
    farther than its reach, so ``clearance`` (the smallest exact distance, or
    the smallest reach when that is lower) is exact whenever it is below
    every reach; :meth:`widen` measures further when needed.
    """

    def __init__(self, points, value, field, closed, reach):
        self.points, self.value = points, value
        self._field = field
        self._ends = _segment_ends(points, closed)
        p0, p1 = self._ends
        if field.k <= FEW and points.shape[1] <= 3:
            # the boxes made on the coordinates as rows, which the few obstacles' bounds
            # read (see :meth:`~laptraj.solvers.obstacle_field.Field.pairs`): no copies
            rows = np.ascontiguousarray(points.T)
            r0, r1 = (rows, np.roll(rows, -1, axis=1)) if closed else (rows[:, :-1],
                                                                         rows[:, 1:])
            self._box = np.minimum(r0, r1).T, np.maximum(r0, r1).T
        else:
            self._box = np.minimum(p0, p1), np.maximum(p0, p1)
        self.m = len(p0)
        self.reach = np.array(reach[0], dtype=float)
        self.seg_reach = None if reach[1] is None else np.array(reach[1], dtype=float)
        #: ``(codes, normals)``: the obstacles' normals at the pairs ``codes`` when it was
        #: linearised at (:meth:`_Loop.step`), for :func:`_same_sides`.
        self.sides = None
        #: Whether the point is a Newton point (:func:`_linearisation_point`).
        self.newton = False
        self._measure()

    def _measure(self) -> None:
        p0, p1 = self._ends
        seg, ob, _ = self._field.pairs(*self._box, self.reach, self.seg_reach)
        self.ob, self.seg = ob, seg
        self.codes = ob.astype(np.int64) * self.m + seg
        self.dist, self.nearest, self.t = self._field.exact(p0[seg], p1[seg], ob)
        low = float(self.reach.min()) if len(self.reach) else np.inf
        self.clearance = min(float(self.dist.min()), low) if len(self.dist) else low

    def margin(self, reach) -> np.ndarray:
        """Each measured pair's reach in ``reach`` (see :meth:`_Loop.margins`)."""
        out = reach[0][self.ob]
        return out if reach[1] is None else np.maximum(out, reach[1][self.seg])

    def widen(self, reach) -> None:
        """Exact distances for every pair within ``reach`` too."""
        ob_reach, seg_reach = reach
        wider = bool((ob_reach > self.reach).any())
        if seg_reach is not None:
            wider |= self.seg_reach is None or bool((seg_reach > self.seg_reach).any())
            self.seg_reach = seg_reach if self.seg_reach is None else np.maximum(
                self.seg_reach, seg_reach)
        if wider:
            self.reach = np.maximum(self.reach, ob_reach)
            self._measure()

    def found(self, codes):
        """``(distance, nearest, t)`` of the pairs ``codes``: measured, or (beyond the
        reach) infinity, the segment's first sample and 0."""
        pos = np.minimum(np.searchsorted(self.codes, codes), max(len(self.codes) - 1, 0))
        hit = self.codes[pos] == codes if len(self.codes) else np.zeros(len(codes), bool)
        seg = (codes % self.m).astype(np.intp)
        dist = np.where(hit, self.dist[pos] if len(self.codes) else 0.0, np.inf)
        nearest = self._ends[0][seg]
        t = np.zeros(len(codes))
        if hit.any():
            nearest[hit], t[hit] = self.nearest[pos[hit]], self.t[pos[hit]]
        return dist, nearest, t


class _Infeasible(Exception):
    """A linearised QP has no solution (its half-spaces contradict each other)."""


class _Loop:
    """What every iteration shares: the problem, the obstacles and the feasibility test."""

    def __init__(self, problem: Problem, obstacles, clearance: float, closed: bool, accept):
        from laptraj.solvers.obstacle_field import field_of

        self.problem = problem
        self.field = field_of(obstacles)
        self.clearance, self.closed, self.accept = clearance, closed, accept
        self.operator = laplacian_operator(problem.a, problem.b, problem.rows, problem.closed)
        #: The pairs linearised so far (obstacle * m + segment, sorted).
        self.active = np.zeros(0, np.int64)
        #: How far inside the clearance a point may be to be linearised at, from a clear
        #: path (see :func:`_iterate`): a thousandth of the smallest obstacle.
        self.tolerated = clearance - SHALLOW * float(self.field.size.min())
        #: Whether the iteration runs from a clear path (see :func:`_iterate`).
        self.safe = False
        #: Whether the first clear path was routed around obstacles that pinch the
        #: size homotopy (see :func:`laptraj.solvers.obstacle_homotopy.restore`).
        self.rerouted = False
        self.qp_iterations = 0
        self.solvers: dict[str, int] = {}
        self.warm = None
        self.info: dict = {}
        #: The last step's half-spaces, their obstacles, its QP's figures and solution.
        self.last: tuple | None = None

    def solve(self, halfspaces=None):
        """The QP with these half-spaces, warm-started from the last working set.

        With half-spaces, a QP the convex solver proves infeasible raises
        :class:`_Infeasible` (the linearisation, not the convex constraints,
        which were solved alone first).
        """
        try:
            points, info = solve_laplacian(self.problem, halfspaces, self.warm)
        except ConstraintError:
            if halfspaces is None:
                raise
            raise _Infeasible from None
        self.warm = info["working"]
        self.info = info
        self.qp_iterations += info["iterations"]
        self.solvers[info["solver"]] = self.solvers.get(info["solver"], 0) + 1
        return points

    def slid(self, at: _Iterate):
        """The last working set's codes with each obstacle contact moved to where it is at
        ``points``: the segment within ``SLIDE`` of its own nearest to its obstacle, and
        on it its nearest point's code (a sample's, at an end; else the segment's).

        Contacts slide along an obstacle from one iteration to the next (a sample or two,
        more after a Newton point): the working set the QP starts from then holds the
        rows that will be tight, not their neighbours', which the active set would
        otherwise add one by one (and drop the old ones).
        """
        if self.last is None or self.last[1] is None or self.warm is None:
            return self.warm
        points = at.points
        n = len(points)
        halfspaces, obstacle_of, info, _ = self.last
        work = info.get("working_rows")
        first = info.get("first")
        if work is None or first is None:
            return self.warm
        work = np.asarray(work, np.intp)
        j = work[(work >= first) & (work < first + len(halfspaces.index))] - first
        if not len(j):
            return self.warm
        m = n if self.closed else n - 1
        ob = np.asarray(obstacle_of, np.intp)[j]
        own = np.asarray(halfspaces.index, np.intp)[j]
        shifts = np.arange(-SLIDE, SLIDE + 1)
        seg = own[:, None] + shifts[None, :]         # (w, 2 SLIDE + 1) candidate segments
        if self.closed:
            seg %= m
        else:
            seg = np.clip(seg, 0, m - 1)
        # (measured at the linearisation point, or beyond the reach there: not a contact)
        dist, _, t = at.found(np.repeat(ob, len(shifts)).astype(np.int64) * m + seg.ravel())
        dist = dist.reshape(seg.shape)
        best = np.argmin(dist, axis=1)
        rows = np.arange(len(j))
        s_best = seg[rows, best]
        t_best = t.reshape(seg.shape)[rows, best]
        codes = np.where(t_best <= 0, 2 * s_best,
                         np.where(t_best >= 1, 2 * ((s_best + 1) % n), 2 * s_best + 1))
        lost = ~np.isfinite(dist[rows, best])   # none measured: the row's own code
        if lost.any():
            codes[lost] = _codes_of(halfspaces, j[lost])
        kept = [int(c) for c in np.asarray(self.warm).tolist() if c < 0]
        return np.array(sorted(set(kept) | set(codes.tolist())), np.int64)

    def margins(self, moves):
        """How near a segment must come to an obstacle to be linearised, after the last
        iteration moved the samples by ``moves`` (max norm, (n,) or one number).

        ``(per obstacle (k,), per segment (m,) or None)``, a pair's margin the
        larger of its two: the clearance plus a quarter of the obstacle's
        size or four times the largest move, or, with more than a few
        obstacles, four times the segment's own largest end move (so that a
        large move elsewhere does not linearise every obstacle near the path).
        """
        moves = np.asarray(moves, dtype=float)
        size = MARGIN * self.field.size
        if self.field.k <= FEW or moves.ndim == 0:
            return self.clearance + np.maximum(size, 4.0 * float(moves.max())), None
        ends = _segment_ends(moves[:, None], self.closed)
        return self.clearance + size, self.clearance + 4.0 * np.maximum(ends[0], ends[1])[:, 0]

    def iterate(self, points, reach, value=None) -> _Iterate:
        if value is None:
            value = objective(self.problem, points, self.operator)
        return _Iterate(points, value, self.field, self.closed, reach)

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
            candidate = self.iterate(trial, (best.reach, best.seg_reach), trial_value)
            if not (candidate.clearance >= self.clearance and self.accept(trial)):
                break
            best = candidate
            factor *= 2.0
        return best

    def step(self, at: _Iterate, moves) -> _Iterate:
        """Linearise at ``at`` (widening the active segments), solve the QP, extrapolate.

        An active segment beyond ``at``'s reach (from an earlier iterate) is
        linearised at its first sample: a valid half-space, inactive there.
        """
        margins = self.margins(moves)
        at.widen(margins)
        near = at.codes[at.dist < at.margin(margins)]
        self.active = unique_sorted(np.concatenate([self.active, near]))
        keep: dict = {}
        halfspaces = _linearise_pairs(at.points, self.field, self.clearance, self.active,
                                      at.found(self.active), self.closed, self.safe, keep)
        if "normals" in keep:
            at.sides = (self.active, keep["normals"])
        if SLIDE:
            self.warm = self.slid(at)
        new = self.solve(halfspaces)
        self.last = (halfspaces, keep.get("obstacles"), self.info, new)
        found = self.iterate(new, (np.full(self.field.k, self.clearance), None))
        if self.accept is not None and not at.newton:
            # (from a Newton point the step's length already has the obstacles' curvature)
            found = self.extrapolate(at.points, found)
        return found


def _codes_of(halfspaces, rows) -> np.ndarray:
    """The warm-start codes of the half-space ``rows`` (see
    :func:`laptraj.solvers.active_laplace._codes`)."""
    from laptraj.solvers.active_laplace import _codes

    return _codes(Halfspaces(halfspaces.index[rows], halfspaces.normals[rows],
                             halfspaces.offsets[rows],
                             None if halfspaces.other is None else halfspaces.other[rows],
                             None if halfspaces.t is None else halfspaces.t[rows]))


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

    def record(self, z: np.ndarray, g: np.ndarray) -> None:
        """Keep the pair ``(z, G(z))`` (restarting when the residual grew)."""
        residual = float(np.abs(g - z).max())
        if self.z and residual > self.residual:
            # The residual grew (the contacts changed): start again from here.
            self.restart()
        self.residual = residual
        self.z.append(z.ravel())
        self.g.append(g.ravel())
        if len(self.z) > self.memory + 1:
            del self.z[0], self.g[0]

    def target(self, g: np.ndarray) -> np.ndarray:
        """The accelerated point from the pairs kept, ``g`` the last ``G(z)``."""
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


def _linearisation_point(loop: _Loop, accelerator, at: _Iterate, found: _Iterate,
                         moves: np.ndarray) -> _Iterate:
    """Where to linearise next: the accelerated point, pulled back while it is unsafe.

    The accelerated point is the contacts' Newton point (:func:`_newton_point`)
    when there is one within ``REACH`` plain steps of ``found``, else
    Anderson's. It is kept within ``REACH`` plain steps of ``found``
    (the plain iteration's point). One with a segment inside an obstacle, or
    whose nearest obstacle point is on the other side of an active segment
    than at the last linearisation point ``at``, could push the path out on
    another side: it is moved back towards ``found``. ``moves``: each sample's
    move from ``at`` to ``found`` (max norm).
    """
    if accelerator is None:
        return found
    accelerator.record(at.points, found.points)
    plain = float(moves.max())
    newton = _newton_point(loop, found)
    if newton is not None and float(np.abs(newton - found.points).max()) <= REACH * plain:
        target = newton
    else:
        newton = None
        target = accelerator.target(found.points)
    reach = loop.margins(moves)
    jump = float(np.abs(target - found.points).max())
    theta = min(1.0, REACH * plain / jump) if jump > 0 else 1.0
    for _ in range(4):
        candidate = loop.iterate(found.points + theta * (target - found.points), reach)
        clear = candidate.clearance >= loop.tolerated if loop.safe else candidate.clearance > 0
        if clear and _same_sides(loop, at, candidate):
            candidate.newton = newton is not None and theta == 1.0
            return candidate
        theta *= 0.5
    accelerator.restart()
    return found


def _newton_point(loop: _Loop, found: _Iterate):
    """The Newton (SQP) point on the last QP's contacts (:mod:`laptraj.solvers.obstacle_newton`)
    from ``found``, or None."""
    if not NEWTON or loop.last is None or loop.last[1] is None:
        return None
    qp = loop.problem.__dict__.get("_active")
    halfspaces, obstacle_of, info, _ = loop.last
    if qp is None or info.get("solver") != "active set":
        return None

    from laptraj.solvers.obstacle_newton import predict

    return predict(qp, loop.field, loop.clearance, found.points, halfspaces, obstacle_of, info,
                   None if loop.closed else found.found)


def _same_sides(loop: _Loop, a: _Iterate, b: _Iterate) -> bool:
    """Whether every active segment sees each obstacle on the same side at ``a`` and ``b``.

    (A segment beyond the reach is represented by its first sample.)
    """
    codes = loop.active
    if not len(codes):
        return True
    ob = (codes // a.m).astype(np.intp)
    if a.sides is not None and a.sides[0] is codes:  # as linearised at a (the same normals)
        na = a.sides[1]
    else:
        na = loop.field.normals(a.found(codes)[1], ob)
    nb = loop.field.normals(b.found(codes)[1], ob)
    return not (np.einsum("ij,ij->i", na, nb) < 0).any()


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
    # Few obstacles: linearised where the convex optimum runs through them.
    # Many (or when that linearisation contradicts itself): from a clear path.
    safe = loop.field.k > FEW
    if not safe:
        try:
            return _iterate(loop, current, False, figures, tol, step_tol, max_iterations,
                            memory)
        except _Infeasible:
            loop.active = np.zeros(0, np.int64)
    from laptraj.solvers.obstacle_homotopy import restore

    at = restore(loop, current)
    if loop.rerouted:
        # A path routed around the obstacles that pinch the homotopy starts
        # farther from its local optimum (see laptraj.solvers.obstacle_route).
        max_iterations *= ROUTED_ITERATIONS
    return _iterate(loop, at, True, figures, tol, step_tol, max_iterations, memory)


def _iterate(loop, at, safe: bool, figures, tol, step_tol, max_iterations, memory):
    """The obstacle iteration from ``at``; ``safe``: ``at`` is clear, and so is every
    point linearised at (a step that is not is shortened until it is, see :func:`_clear_step`)."""
    problem, clearance = loop.problem, loop.clearance
    loop.safe = safe
    scale = max(float(np.max(np.ptp(problem.reference, axis=0))), 1e-300)
    accelerator = _Accelerator(memory) if memory else None
    best = None
    if safe and at.clearance >= clearance * (1 - 1e-12) - 1e-12 * scale:
        best = at.points, at.value
    history: list[float] = []
    moves = np.zeros(len(at.points))
    converged = False
    for iteration in range(1, max_iterations + 1):
        try:
            found, full = loop.step(at, moves), True
        except _Infeasible:
            if not safe:
                raise
            break   # (a rounding-level contradiction at a clear point: keep the best)
        if safe and found.clearance < loop.tolerated:
            found, full = _clear_step(loop, at, found)
            if found is None:
                break
        value = found.value
        clear = bool(found.clearance >= clearance * (1 - 1e-12) - 1e-12 * scale)
        moves = np.abs(found.points - at.points).max(axis=1)
        step = float(moves.max())
        edit = max(float(np.abs(found.points - problem.reference).max()), 1e-300)
        change = abs(history[-1] - value) / max(value, 1e-300) if history else np.inf
        history.append(value)
        figures.update(scp_iterations=iteration, scp_objective_change=float(change),
                       scp_step=step / edit, objective=value)
        if clear and (best is None or value <= best[1]):
            best = found.points, value
        if clear and full and change <= tol and step <= step_tol * edit:
            converged = True
            break
        at = _linearisation_point(loop, accelerator, at, found, moves)
    figures["scp_converged"] = converged
    if converged:
        points = found.points
    elif best is None:
        raise SolverError(f"no path clear of every obstacle was found in {max_iterations} "
                          "iterations of the obstacle linearisation")
    else:
        points, figures["objective"] = best
    figures["qp_iterations"] = loop.qp_iterations
    figures["qp_solvers"] = dict(loop.solvers)
    figures["scp_history"] = [float(v) for v in history]
    return points, figures


def _clear_step(loop, at, found):
    """``(point, whole step)``: ``found``, or the longest of ``at + 2^-j (found - at)`` clear
    of every obstacle (``at`` is clear; the convex constraints and the objective's
    decrease hold along the way, both being convex)."""
    step = found.points - at.points
    for j in range(1, 11):
        trial = loop.iterate(at.points + 0.5**j * step, (at.reach, at.seg_reach))
        if trial.clearance >= loop.tolerated:
            return trial, False
    return None, False
