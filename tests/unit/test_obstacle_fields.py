"""Many obstacles: the vectorised geometry against per-obstacle references,
and edits through random fields of discs and spheres.

The pairs a :class:`~laptraj.solvers.obstacle_field.Field` finds are
checked against every pair bounded one by one; its linearisation against
the per-obstacle one laptraj used before (reproduced here, obstacle by
obstacle); :func:`~laptraj.solvers.obstacles.closest` and the final check
against the distance of every segment to every obstacle. Edits through
fields built around a known clear path are checked by brute force (samples
and points along every segment) and for local optimality (no feasible small
step along random directions lowers the objective).
"""

from __future__ import annotations

import io

import numpy as np
import pytest

from laptraj import ConstraintError, Trajectory, read_constraints, resolve
from laptraj.constraints.check import worst
from laptraj.constraints.system import Obstacle
from laptraj.solvers import qp
from laptraj.solvers.constrained import laplace_constrained
from laptraj.solvers.obstacle_field import Field
from laptraj.solvers.obstacles import (
    _perpendicular,
    closest,
    linearise,
    segment_distances,
)
from tests.constraint_problems import lowering_steps

T = np.linspace(0.0, 1.0, 201)
PROBE = np.linspace(0.0, 1.0, 41)


def mixed_field(d, k, rng, spread=6.0, separated=False):
    """``k`` spheres and boxes; ``separated``: on a grid, far apart."""
    out = []
    for j in range(k):
        if separated:
            centre = np.zeros(d)
            centre[0], centre[1 % d] = 4.0 * (j % 5), 4.0 * (j // 5)
        else:
            centre = rng.uniform(-spread, spread, d)
        size = rng.uniform(0.2, 1.0) * (8.0 if j == 3 and not separated else 1.0)  # a big one
        if j % 3 == 2:
            half = size * rng.uniform(0.5, 1.0, d)
            out.append(Obstacle("box", f"o{j}", lo=centre - half, hi=centre + half))
        else:
            out.append(Obstacle("sphere", f"o{j}", center=centre, radius=size))
    return tuple(out)


def walk(d, n, rng, spread=6.0):
    points = np.cumsum(rng.normal(0, 0.3, (n, d)), axis=0)
    points[n // 2] = points[n // 2 - 1] + 9.0          # one long segment
    return np.clip(points, -spread, spread)


@pytest.mark.parametrize("d", [2, 3])
def test_pairs_are_every_pair_within_its_reach(d):
    rng = np.random.default_rng(d)
    obstacles = mixed_field(d, 300, rng)
    field = Field(obstacles)
    points = walk(d, 400, rng)
    p0, p1 = points[:-1], points[1:]
    lo, hi = np.minimum(p0, p1), np.maximum(p0, p1)
    reach = rng.uniform(0.0, 0.6, field.k)
    seg_reach = rng.uniform(0.0, 0.6, len(p0))
    for sr in (None, seg_reach):
        seg, ob, bound = field.pairs(lo, hi, reach, sr)
        # brute force: every pair bounded by the per-obstacle bound
        every = np.column_stack([_bound(lo, hi, o) for o in obstacles])
        limit = reach[None, :] if sr is None else np.maximum(reach[None, :], sr[:, None])
        want = np.argwhere(every <= limit)
        got = np.column_stack([seg, ob])
        assert len(want) > 100
        np.testing.assert_array_equal(got[np.lexsort((got[:, 0], got[:, 1]))],
                                      want[np.lexsort((want[:, 0], want[:, 1]))])
        np.testing.assert_allclose(bound, every[seg, ob], rtol=0, atol=1e-12)


def _bound(lo, hi, ob):
    """Each box's (rows of lo, hi) distance from the obstacle, or from its centre less the
    radius."""
    if ob.shape == "sphere":
        gap = np.maximum(np.maximum(lo - ob.center, ob.center - hi), 0.0)
        return np.sqrt((gap * gap).sum(axis=1)) - ob.radius
    gap = np.maximum(np.maximum(lo - ob.hi, ob.lo - hi), 0.0)
    return np.sqrt((gap * gap).sum(axis=1))


@pytest.mark.parametrize("d", [2, 3])
def test_pair_distances_match_the_per_obstacle_closed_forms(d):
    rng = np.random.default_rng(10 + d)
    obstacles = mixed_field(d, 40, rng)
    field = Field(obstacles)
    points = walk(d, 300, rng)
    p0, p1 = points[:-1], points[1:]
    seg, ob = np.divmod(np.arange(len(p0) * field.k), field.k)
    dist, nearest, t = field.exact(p0[seg], p1[seg], ob)
    for k, obstacle in enumerate(obstacles):
        want = segment_distances(points, obstacle)
        mine = ob == k
        np.testing.assert_allclose(dist[mine], want[0], rtol=0, atol=1e-13)
        np.testing.assert_allclose(nearest[mine], want[1], rtol=0, atol=1e-13)
        np.testing.assert_allclose(field.distance(points, np.full(len(points), k)),
                                   obstacle.distance(points), rtol=0, atol=1e-13)


def reference_linearise(points, obstacles, clearance, active):
    """The per-obstacle linearisation (one obstacle at a time, as laptraj did before)."""
    n, d = points.shape
    idx, other, ts, normals, offsets = [], [], [], [], []
    for ob, segs in zip(obstacles, active, strict=True):
        if not len(segs):
            continue
        dist, nearest, t = (a[segs] for a in segment_distances(points, ob))
        normal = _ref_normals(nearest, ob)
        inside = (dist <= 0) | (np.linalg.norm(normal, axis=1) == 0)
        if inside.any():
            normal[inside] = _ref_sides(points, segs, inside, ob)
            t = np.where(inside, 0.5, t)
        ends = np.unique(np.concatenate([segs, segs + 1]))
        end_normal = _ref_normals(points[ends], ob)
        end_inside = (ob.distance(points[ends]) <= 0) | (np.linalg.norm(end_normal, axis=1) == 0)
        for k in np.flatnonzero(end_inside):
            owner = np.flatnonzero((segs == ends[k]) | (segs + 1 == ends[k]))[0]
            end_normal[k] = normal[owner]
        idx += [segs, ends]
        other += [segs + 1, ends]
        ts += [t, np.zeros(len(ends))]
        normals += [normal, end_normal]
        offsets += [ob.support(normal) + clearance, ob.support(end_normal) + clearance]
    return tuple(np.concatenate(a) for a in (idx, other, ts, normals, offsets))


def _ref_normals(x, ob):
    toward = x - ob.center if ob.shape == "sphere" else x - np.clip(x, ob.lo, ob.hi)
    length = np.linalg.norm(toward, axis=1)
    size = ob.radius if ob.shape == "sphere" else 0.5 * np.linalg.norm(ob.hi - ob.lo)
    ok = length > 1e-12 * size
    out = np.zeros_like(toward)
    out[ok] = toward[ok] / length[ok, None]
    return out


def _ref_sides(points, segs, inside, ob):
    centre = ob.center if ob.shape == "sphere" else 0.5 * (ob.lo + ob.hi)
    size = ob.radius if ob.shape == "sphere" else 0.5 * np.linalg.norm(ob.hi - ob.lo)
    bad = segs[inside]
    out = np.zeros((len(bad), points.shape[1]))
    for run in np.split(np.arange(len(bad)), np.flatnonzero(np.diff(bad) != 1) + 1):
        samples = np.arange(bad[run[0]], bad[run[-1]] + 2)
        chord = points[samples[-1]] - points[samples[0]]
        u = chord / np.linalg.norm(chord)
        offsets = points[samples] - centre
        offsets -= np.outer(offsets @ u, u)
        side = offsets.mean(axis=0)
        if np.linalg.norm(side) <= 1e-9 * size:
            side = _perpendicular(chord)
        out[run] = side / np.linalg.norm(side)
    return out


@pytest.mark.parametrize("d", [2, 3])
def test_linearisation_matches_the_per_obstacle_one(d):
    rng = np.random.default_rng(20 + d)
    obstacles = mixed_field(d, 12, rng, separated=True)
    # a path through every obstacle (crossing several of them) and beside others
    centres = np.array([o.center if o.shape == "sphere" else 0.5 * (o.lo + o.hi)
                        for o in obstacles])
    points = np.concatenate([np.linspace(a, b, 15, endpoint=False)
                             for a, b in zip(centres[:-1], centres[1:], strict=True)])
    points = points + rng.normal(0, 0.05, points.shape)
    active = [np.flatnonzero(segment_distances(points, o)[0] < 1.0) for o in obstacles]
    hs = linearise(points, obstacles, 0.1, active)
    want = reference_linearise(points, obstacles, 0.1, active)
    assert len(want[0]) > 50
    for got, expected in zip((hs.index, hs.other, hs.t, hs.normals, hs.offsets), want,
                             strict=True):
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-13)


@pytest.mark.parametrize("d", [2, 3])
def test_closest_and_the_check_match_every_segment_against_every_obstacle(d):
    rng = np.random.default_rng(30 + d)
    obstacles = mixed_field(d, 200, rng)
    points = walk(d, 250, rng)
    every = np.array([segment_distances(points, o)[0] for o in obstacles])    # (k, m)
    ob, dist, seg = closest(points, obstacles, within=0.3)
    smallest = every.min(axis=1)
    want = np.flatnonzero(smallest <= smallest.min() + 0.3)
    np.testing.assert_array_equal(ob, want)
    np.testing.assert_allclose(dist, smallest[want], rtol=0, atol=1e-13)
    np.testing.assert_array_equal(seg, every[want].argmin(axis=1))
    # the check's worst obstacle: the largest shortfall beyond its slack, over all
    system = _system(points, obstacles, clearance=0.2)
    v = worst(system, points)["obstacle"]
    sizes = np.array([o.radius if o.shape == "sphere" else 0.5 * np.linalg.norm(o.hi - o.lo)
                      for o in obstacles])
    excess = 0.2 - smallest - 1e-9 * np.maximum(0.2, sizes)
    k = int(np.argmax(excess))
    assert v.where == obstacles[k].where and v.sample == int(every[k].argmin())
    assert v.amount == pytest.approx(0.2 - smallest[k], abs=1e-13)


def _system(points, obstacles, clearance):
    from laptraj.constraints.system import System

    return System(np.zeros(0, np.intp), np.zeros((0, points.shape[1])), np.zeros(0),
                  np.zeros(0, bool), obstacles=tuple(obstacles), clearance=clearance)


# -- edits through random fields ------------------------------------------------------


def field_case(seed, d, n=120, k=150, radius=0.25):
    """A wave, its start held and its goal moved; ``k`` discs (spheres) placed at random,
    none within 0.05 of a known clear path (the convex optimum with a bump), the start
    or the goal."""
    s = np.linspace(0, 1, n)
    cols = [10 * s, np.sin(2 * np.pi * s)] + ([np.cos(3 * s)] if d == 3 else [])
    P = np.column_stack(cols)
    goal = P[-1] + np.r_[0.5, 1.5, np.zeros(d - 2)]
    text = (f"constraints:\n  - {{index: 0, position: {P[0].tolist()}}}\n"
            f"  - {{index: -1, position: {goal.tolist()}}}\n")
    t = Trajectory(tuple("xyz"[:d]), P, None)
    X0, _ = laplace_constrained(P, resolve(read_constraints(io.StringIO(text), "c.yaml"), t))
    bump = np.zeros(d)
    bump[1] = 1.0
    C = X0 + 0.6 * np.sin(np.pi * s)[:, None] * bump
    rng = np.random.default_rng(seed)
    lo, hi = np.minimum(X0.min(0), C.min(0)) - 1, np.maximum(X0.max(0), C.max(0)) + 1
    centres: list = []
    while len(centres) < k:
        c = lo + rng.random(d) * (hi - lo)
        ob = Obstacle("sphere", "x", center=c, radius=radius)
        if segment_distances(C, ob)[0].min() > 0.05 and min(
                np.linalg.norm(c - P[0]), np.linalg.norm(c - goal)) > radius + 0.05:
            centres.append(c)
    text += "obstacles:\n" + "".join(
        f"  - sphere: {{center: {c.tolist()}, radius: {radius}}}\n" for c in centres)
    system = resolve(read_constraints(io.StringIO(text), "c.yaml"), t)
    return P, X0, C, system


def brute_clearance(X, obstacles, t=T):
    """The smallest distance of the samples and of ``t`` points along every segment."""
    along = (X[:-1, None] + t[None, :, None] * np.diff(X, axis=0)[:, None]).reshape(-1, X.shape[1])
    return min(min(float(o.distance(along).min()), float(o.distance(X).min()))
               for o in obstacles)


def objective(P, X):
    n = len(P)
    a = np.full(n, 0.5)
    a[0], a[-1] = 0.0, 1.0
    return qp.objective(qp.Problem(P, a, 1 - a, np.ones(n, dtype=bool)), X)


@pytest.mark.parametrize("seed,d", [(0, 2), (7, 2), (0, 3), (3, 3)])
def test_edit_through_a_random_field_is_clear_and_locally_optimal(seed, d):
    P, X0, C, system = field_case(seed, d, k=150 if d == 2 else 300, radius=0.25 if d == 2
                                  else 0.3)
    obstacles = system.obstacles
    assert brute_clearance(X0, obstacles) < -0.15      # the convex optimum runs through discs
    assert brute_clearance(C, obstacles) > 0.04        # and a clear path exists
    _assert_clear_local_optimum(P, system, seed)


def _assert_clear_local_optimum(P, system, seed):
    """The edit converges, keeps clear (brute force) and no feasible small step along
    random directions (the held samples kept) lowers its objective."""
    obstacles = system.obstacles
    X, figures = laplace_constrained(P, system)
    assert figures["scp_converged"]
    assert brute_clearance(X, obstacles) >= -1e-9 * 0.25
    np.testing.assert_array_equal(X[system.indices], system.targets)
    f0 = objective(P, X)
    near = [o for o in obstacles if segment_distances(X, o)[0].min() < 0.1]  # (steps < 1e-3)
    rng = np.random.default_rng(seed)
    free = np.ones(len(P), dtype=bool)
    free[system.indices] = False

    def lowers(Y):
        return objective(P, Y) < f0 * (1 - 1e-7) and brute_clearance(Y, near, PROBE) >= 0

    assert lowering_steps(X, free, rng, 100, lowers) == 0


@pytest.mark.parametrize("seed,n,k", [(9, 80, 100), (10, 80, 100), (2, 120, 150)])
def test_a_pinched_homotopy_is_routed_around_to_a_clear_local_optimum(seed, n, k, monkeypatch):
    """Fields where the size homotopy is pinched between discs that overlap at full size
    (it stops short of full size, as it did before routing): a route of free cells
    around them gives a first clear path, and the loop a clear local optimum."""
    from laptraj.solvers import obstacle_route

    P, X0, C, system = field_case(seed, 2, n=n, k=k)
    assert brute_clearance(X0, system.obstacles) < -0.15
    assert brute_clearance(C, system.obstacles) > 0.04
    routed = []
    reroute = obstacle_route.reroute

    def recorded(loop, z):
        y = reroute(loop, z)
        routed.append(y is not None)
        return y

    monkeypatch.setattr(obstacle_route, "reroute", recorded)
    _assert_clear_local_optimum(P, system, seed)
    assert routed and routed[-1]


def test_routes_keep_to_free_boxes_that_share_cells():
    """The route's boxes: each free of occupied cells, consecutive ones overlapping, the
    route's cells face-adjacent and inside the boxes."""
    from laptraj.solvers.obstacle_route import _pieces

    occupied = np.zeros((12, 9), dtype=bool)
    occupied[3:9, 2:6] = True                 # a block to go around
    cells = [(1, 1)] + [(1, j) for j in range(2, 8)] + [(i, 7) for i in range(2, 11)] \
        + [(10, j) for j in range(6, 0, -1)]
    cells = np.array(cells)
    assert (np.abs(np.diff(cells, axis=0)).sum(axis=1) == 1).all()
    pieces = _pieces(cells, occupied)
    for (lo, hi, first), nxt in zip(pieces, pieces[1:] + [None], strict=True):
        assert not occupied[lo[0]:hi[0] + 1, lo[1]:hi[1] + 1].any()
        last = nxt[2] if nxt is not None else len(cells) - 1
        inside = cells[first:last + 1]
        assert ((inside >= lo) & (inside <= hi)).all()
    assert [p[2] for p in pieces][0] == 0 and len(pieces) == 3


def test_a_start_enclosed_by_discs_is_an_honest_error():
    """No clear path exists (a ring of overlapping discs around the held start): the
    error says so and names an obstacle, not the convex constraints."""
    n = 60
    P = np.column_stack([np.linspace(0, 6, n), np.zeros(n)])
    ring = [[float(1.5 * np.cos(a)), float(1.5 * np.sin(a))] for a in np.linspace(0, 2 * np.pi, 16,
                                                                   endpoint=False)]
    text = ("constraints:\n  - {index: 0, position: [0, 0]}\n"
            "  - {index: -1, position: [6, 0.5]}\nobstacles:\n"
            + "".join(f"  - sphere: {{center: {c}, radius: 0.5}}\n" for c in ring))
    t = Trajectory(("x", "y"), P, None)
    system = resolve(read_constraints(io.StringIO(text), "c.yaml"), t)
    with pytest.raises(ConstraintError) as err:
        laplace_constrained(P, system)
    message = str(err.value)
    assert "no path clear of every obstacle" in message
    assert "c.yaml:" in message and "obstacles[" in message
    assert "cannot all be met" not in message


@pytest.mark.parametrize("d", [1, 2, 3])
@pytest.mark.parametrize("spheres_only", [True, False])
def test_few_obstacles_passes_match_one_obstacle_at_a_time_bit_for_bit(d, spheres_only):
    # A few obstacles (the coordinate-row bounds, the passes per shape) against a
    # field of each obstacle alone and the row-major bound: the same bits.
    from laptraj.solvers.obstacle_field import _bound

    rng = np.random.default_rng(40 + d)
    if d == 1:
        obstacles = (Obstacle("sphere", "a", center=np.array([0.5]), radius=0.7),
                     Obstacle("box", "b", lo=np.array([2.0]), hi=np.array([2.5])))
    else:
        obstacles = mixed_field(d, 3, rng, spread=2.0)
    if spheres_only:
        obstacles = tuple(ob for ob in obstacles if ob.shape == "sphere")
    field = Field(obstacles)
    points = np.cumsum(rng.normal(0, 0.4, (400, d)), axis=0) * np.exp(rng.normal(0, 1, (400, 1)))
    p0, p1 = points[:-1], points[1:]
    lo, hi = np.minimum(p0, p1), np.maximum(p0, p1)
    seg, ob, bound = field.pairs(lo, hi, np.full(field.k, 1.5))
    for k, one in enumerate(field._one):
        whole = _bound(lo, hi, *one)
        want = np.flatnonzero(whole <= 1.5)
        assert np.array_equal(seg[ob == k], want)
        assert np.array_equal(bound[ob == k], whole[want])
    pair = np.repeat(np.arange(len(p0)), field.k), np.tile(np.arange(field.k), len(p0))
    order = np.argsort(pair[1], kind="stable")
    s, o = pair[0][order], pair[1][order]
    dist, nearest, t = field.exact(p0[s], p1[s], o)
    normal = field.normals(nearest, o)
    support = field.support(normal, o)
    for k, obstacle in enumerate(obstacles):
        mine = o == k
        want = segment_distances(points, obstacle)
        assert np.array_equal(s[mine], np.arange(len(p0)))
        assert np.array_equal(t[mine], want[2]) and np.array_equal(nearest[mine], want[1])
        assert np.array_equal(dist[mine], obstacle.distance(nearest[mine]))
        x = nearest[mine]
        toward = x - (obstacle.center if obstacle.shape == "sphere"
                      else np.clip(x, obstacle.lo, obstacle.hi))
        length = np.linalg.norm(toward, axis=1)
        ok = length > 1e-12 * field.size[k]
        assert np.array_equal(normal[mine][ok], toward[ok] / length[ok, None])
        assert not normal[mine][~ok].any()
        alone = Field((obstacle,))
        assert np.array_equal(support[mine], alone.support(normal[mine], np.zeros(ok.size, int)))
        assert np.array_equal(field.distance(points, np.full(len(points), k)),
                              obstacle.distance(points))
