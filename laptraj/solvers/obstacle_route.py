"""A first clear path where the size homotopy is pinched: routes through free cells.

The homotopy of :mod:`laptraj.solvers.obstacle_homotopy` keeps the path in
the homotopy class it starts in. Where that class has no clear member (the
path passes between obstacles that overlap at full size, or between a
cluster's members), it stops short of full size. :func:`reroute` then
leaves the path where it is clear and replaces each stretch that is not
(a *run*: the samples between two clear *anchors*) by a corridor of free
boxes found on a grid:

* The grid's cells are cubes of side ``CELL`` times the smallest obstacle's
  size; a cell is free when it keeps the clearance (plus ``FREE_MARGIN`` of
  a cell) from every obstacle (:meth:`Field.pairs` of the cells' boxes).
* Each anchor gets a cube around it that is free (its distance from the
  obstacles, less the clearance, over ``sqrt(d)``); the shortest route of
  face-adjacent free cells from the cells meeting one anchor's cube to those
  meeting the other's is searched in a window around the run
  (``scipy.sparse.csgraph.dijkstra``), the window doubled while no route is
  found, up to the scene.
* The route is cut into boxes greedily (each the largest bounding box of
  consecutive route cells that holds no occupied cell, found from a table
  of sums of the occupied cells), consecutive boxes sharing a cell. The
  run's samples are spread along them by the route's length: one sample in
  each pair of consecutive boxes' intersection, the others in one box, so
  both ends of every segment of the run lie in one free box and the segment
  with them.
* The convex problem is solved with each run sample kept in its box and
  the path elsewhere kept to the obstacles' tangent half-spaces at the
  current path (clear there), the pairs that the solution brings within the
  clearance added until it keeps clear of every obstacle.

The current path with the run samples moved into their boxes meets every
one of those rows, so the problem is feasible unless a convex constraint of
a run sample (a region, a direction) excludes its box. The result keeps
clear of every obstacle at full size; the obstacle loop then moves it to a
local optimum. Every step is deterministic; the grid holds at most
``MAX_CELLS`` cells per window. Only open paths are routed (on a closed
one the homotopy's error stands).
"""

from __future__ import annotations

import numpy as np

#: A cell's side, in units of the smallest obstacle's size.
CELL = 0.5
#: A free cell keeps the clearance plus this fraction of a cell from every obstacle.
FREE_MARGIN = 0.01
#: Largest number of cells of one window.
MAX_CELLS = 1 << 21
#: Samples added beyond the stretch that is not clear on each side of a run.
PAD = 2
#: Rounds of pairs added to the corridor's convex problem.
ROUNDS = 8
#: Times the cells are halved when no route is found.
REFINE = 2
#: Attempts at one run (each widening it when its anchors or samples do not suffice).
ATTEMPTS = 6


class _Grid:
    """The lattice of cells over the scene: ``origin``, side ``h``, ``shape`` cells."""

    def __init__(self, loop, z, h: float):
        field = loop.field
        self.field, self.clearance = field, loop.clearance
        self.h = h
        lo = np.minimum(z.min(axis=0), field.lo.min(axis=0)) - 2.0 * h - loop.clearance
        hi = np.maximum(z.max(axis=0), field.hi.max(axis=0)) + 2.0 * h + loop.clearance
        self.origin = lo
        self.first = np.zeros(len(lo), np.int64)
        self.stop = np.ceil((hi - lo) / h).astype(np.int64)
        bounds = loop.problem.bounds
        if bounds is not None:      # only the cells inside the workspace
            self.first = np.maximum(self.first, np.ceil((bounds.lo - lo) / h).astype(np.int64))
            self.stop = np.minimum(self.stop, np.floor((bounds.hi - lo) / h).astype(np.int64))

    def window(self, lo, hi):
        """The cell range ``(first, shape)`` covering the box ``[lo, hi]`` (clipped)."""
        first = np.maximum(np.floor((lo - self.origin) / self.h).astype(np.int64), self.first)
        stop = np.minimum(np.ceil((hi - self.origin) / self.h).astype(np.int64), self.stop)
        return first, np.maximum(stop - first, 0)

    def covers_scene(self, first, shape) -> bool:
        return bool((first <= self.first).all() and (first + shape >= self.stop).all())

    def boxes(self, first, cells):
        """The boxes ``(lo, hi)`` of the cells ``cells`` (P, d) of the window at ``first``."""
        lo = self.origin + (first + cells) * self.h
        return lo, lo + self.h

    def occupied(self, first, shape) -> np.ndarray:
        """Which cells of the window come within the clearance (plus the margin) of an
        obstacle (a boolean array of ``shape``)."""
        cells = np.indices(shape).reshape(len(shape), -1).T
        lo, hi = self.boxes(first, cells)
        reach = np.full(self.field.k, self.clearance + FREE_MARGIN * self.h)
        seg = self.field.pairs(lo, hi, reach)[0]
        out = np.zeros(len(cells), dtype=bool)
        out[seg] = True
        return out.reshape(shape)


def reroute(loop, z):
    """A path clear of every obstacle at full size from ``z`` (which meets the convex
    constraints), its clear stretches kept near, or None when none was found.

    Tried on cells of ``CELL`` times the smallest obstacle's size, then on cells
    halved ``REFINE`` times (a gap narrower than two cells may hold no free cell).
    """
    if loop.closed or loop.field.k == 0:
        return None
    bad = _bad_segments(loop, z)
    if not len(bad):
        return z
    for level in range(REFINE + 1):
        y = _reroute(loop, z, bad, CELL * float(loop.field.size.min()) / 2.0**level)
        if y is not None:
            return y
    return None


def _reroute(loop, z, bad, h: float):
    """:func:`reroute` on cells of side ``h``."""
    from laptraj.solvers.obstacles import _Infeasible

    n = len(z)
    grid = _Grid(loop, z, h)
    room = _anchor_room(loop, z, grid.h)
    held = np.zeros(n, dtype=bool)
    held[loop.problem.fixed] = True
    runs = _runs(bad, n, held)
    boxes: dict[int, tuple] = {}
    done: list[tuple[int, int]] = []
    queue = list(runs)
    attempts = 0
    while queue:
        a, b = queue.pop(0)
        a, b = _merge(a, b, done, boxes)
        found = _route(grid, z, room, held, a, b)
        if isinstance(found, tuple):            # widen the run and try again
            attempts += 1
            if attempts > ATTEMPTS * len(runs):
                return None
            queue.insert(0, found)
            continue
        if found is None:
            return None
        for i, box in found.items():
            boxes[i] = box if i not in boxes else _meet(boxes[i], box)
        done.append((a, b))
    try:
        y = _corridor_solve(loop, z, done, boxes)
    except _Infeasible:
        return None
    found = loop.iterate(y, (np.full(loop.field.k, loop.clearance), None), value=0.0)
    return y if found.clearance >= loop.tolerated else None


def _bad_segments(loop, z) -> np.ndarray:
    """The segments of ``z`` within the clearance of an obstacle (full size), sorted."""
    from laptraj._validate import unique_sorted

    found = loop.iterate(z, (np.full(loop.field.k, loop.clearance), None), value=0.0)
    return unique_sorted(found.seg[found.dist < loop.clearance].astype(np.int64))


def _anchor_room(loop, z, h: float) -> np.ndarray:
    """Half the side of a free cube around each sample (at most a cell; 0 when the sample
    is within the clearance)."""
    field, clearance = loop.field, loop.clearance
    reach = clearance + 2.0 * h * np.sqrt(z.shape[1])
    seg, ob, _ = field.pairs(z, z, np.full(field.k, reach))
    dist = np.full(len(z), np.inf)
    np.minimum.at(dist, seg, field.distance(z[seg], ob))
    room = (dist - clearance - FREE_MARGIN * h) / np.sqrt(z.shape[1])
    return np.clip(room, 0.0, h)


def _runs(bad, n: int, held) -> list[tuple[int, int]]:
    """The stretches of samples ``(a, b)`` around the segments ``bad``: a run from
    ``PAD`` samples before its first segment to ``PAD`` after its last, runs that
    overlap joined, split at held samples inside."""
    out: list[tuple[int, int]] = []
    for s in bad.tolist():
        a, b = max(s - PAD, 0), min(s + 1 + PAD, n - 1)
        if out and a < out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((a, b))
    split: list[tuple[int, int]] = []
    for a, b in out:
        inner = np.flatnonzero(held[a + 1:b]) + a + 1
        edges = [a, *inner.tolist(), b]
        split += [(p, q) for p, q in zip(edges[:-1], edges[1:], strict=True) if q > p]
    return split


def _merge(a: int, b: int, done, boxes):
    """The run ``(a, b)`` joined with the routed runs it overlaps (their boxes dropped)."""
    while True:
        hit = [r for r in done if r[0] < b and a < r[1]]
        if not hit:
            return a, b
        for r in hit:
            done.remove(r)
            for i in range(r[0], r[1] + 1):
                boxes.pop(i, None)
            a, b = min(a, r[0]), max(b, r[1])


def _meet(one, other):
    return np.maximum(one[0], other[0]), np.minimum(one[1], other[1])


def _route(grid, z, room, held, a: int, b: int):
    """The boxes ``{sample: (lo, hi)}`` of the run ``a .. b``; a wider run ``(a, b)`` to
    try instead; or None (no route: the run cannot be widened, or no free route)."""
    n = len(z)
    wider = _wider_anchors(room, held, a, b, grid.h, n)
    if wider != (a, b):
        return wider if wider is not None else None
    ends = [(z[i] - room[i], z[i] + room[i]) for i in (a, b)]
    span = z[a:b + 1]
    grow = max(0.5 * float(np.ptp(span, axis=0).max()), 8.0 * grid.h)
    while True:
        first, shape = grid.window(span.min(axis=0) - grow, span.max(axis=0) + grow)
        if np.prod(shape) > MAX_CELLS or not shape.all():
            return None
        occupied = grid.occupied(first, shape)
        cells = _shortest(grid, first, shape, occupied, ends)
        if cells is not None:
            break
        if grid.covers_scene(first, shape):
            return None
        grow *= 2.0
    pieces = _pieces(cells, occupied)
    boxes = [ends[0]]
    for lo, hi, _ in pieces:
        boxes.append((grid.origin + (first + lo) * grid.h,
                      grid.origin + (first + hi + 1) * grid.h))
    boxes.append(ends[1])
    inner = b - a - 1
    need = len(boxes) - 1                    # one sample in each pair's intersection
    if inner < need:
        grow_by = (need - inner + 1) // 2 + 1
        return (max(a - grow_by, 0), min(b + grow_by, n - 1)) if (a > 0 or b < n - 1) \
            else None
    at = np.array([0.0] + [float(p[2]) for p in pieces[1:]] + [float(len(cells) - 1)])
    at /= max(float(len(cells) - 1), 1.0)
    t = a + 1 + np.rint(at * (inner - 1)).astype(np.int64)
    for j in range(1, need):
        t[j] = max(t[j], t[j - 1] + 1)
    for j in range(need - 1, -1, -1):
        t[j] = min(t[j], b - 1 - (need - 1 - j))
    out = {}
    for i in range(a, b + 1):
        j = int(np.searchsorted(t, i))
        if j < need and t[j] == i:
            out[i] = _meet(boxes[j], boxes[j + 1])
        else:
            out[i] = boxes[j]
    return out


def _wider_anchors(room, held, a: int, b: int, h: float, n: int):
    """The run ``(a, b)`` with its anchors moved out to samples with room for a free cube
    of at least a quarter of a cell; None when a held sample or an end stops it."""
    def good(i):
        return room[i] >= 0.25 * h

    while not good(a):
        if a == 0 or held[a]:
            return None
        a -= 1
    while not good(b):
        if b == n - 1 or held[b]:
            return None
        b += 1
    return a, b


def _shortest(grid, first, shape, occupied, ends):
    """The shortest route of face-adjacent free cells (window indices, (L, d)) from a cell
    meeting the first end box to one meeting the second, or None."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import dijkstra

    d = len(shape)
    free = ~occupied.ravel()
    index = np.arange(free.size).reshape(shape)
    rows, cols = [], []
    for axis in range(d):
        lo = index.take(np.arange(shape[axis] - 1), axis=axis).ravel()
        hi = index.take(np.arange(1, shape[axis]), axis=axis).ravel()
        keep = free[lo] & free[hi]
        rows.append(lo[keep])
        cols.append(hi[keep])
    r, c = np.concatenate(rows), np.concatenate(cols)
    graph = sp.csr_matrix((np.ones(len(r)), (r, c)), shape=(free.size, free.size))
    touch = [_touching(grid, first, shape, lo, hi) for lo, hi in ends]
    sources, targets = (t[free[t]] for t in touch)
    if not len(sources) or not len(targets):
        return None
    dist, pred, _ = dijkstra(graph, directed=False, indices=sources, min_only=True,
                             return_predecessors=True)
    reach = dist[targets]
    if not np.isfinite(reach).any():
        return None
    j = int(targets[int(np.argmin(reach))])
    path = [j]
    while pred[j] >= 0:
        j = int(pred[j])
        path.append(j)
    return np.array(np.unravel_index(np.array(path[::-1]), shape)).T


def _touching(grid, first, shape, lo, hi) -> np.ndarray:
    """Flat indices of the window's cells whose interior meets the box ``[lo, hi]``."""
    a = np.floor((lo - grid.origin) / grid.h).astype(np.int64) - first
    e = np.ceil((hi - grid.origin) / grid.h).astype(np.int64) - first
    a, e = np.maximum(a, 0), np.minimum(e, shape)
    if (e <= a).any():
        return np.zeros(0, np.int64)
    cells = np.indices(e - a).reshape(len(shape), -1).T + a
    return np.ravel_multi_index(cells.T, shape)


def _pieces(cells, occupied):
    """The route cut into boxes ``(lo, hi, first route cell)`` (window indices, ``hi``
    inclusive), each the bounding box of consecutive route cells holding no occupied
    cell, consecutive ones sharing a route cell."""
    d = cells.shape[1]
    table = np.pad(occupied.astype(np.int64), [(1, 0)] * d)
    for axis in range(d):
        table = np.cumsum(table, axis=axis)
    corners = np.array(np.meshgrid(*[[0, 1]] * d, indexing="ij")).reshape(d, -1).T
    signs = (-1) ** (d - corners.sum(axis=1))

    def free(lo, hi):
        at = np.where(corners == 1, hi + 1, lo)
        return int((table[tuple(at.T)] * signs).sum()) == 0

    if len(cells) == 1:
        return [(cells[0], cells[0], 0)]
    out = []
    i = 0
    while i < len(cells) - 1:
        lo, hi = np.minimum(cells[i], cells[i + 1]), np.maximum(cells[i], cells[i + 1])
        j = i + 1
        while j + 1 < len(cells):
            nlo, nhi = np.minimum(lo, cells[j + 1]), np.maximum(hi, cells[j + 1])
            if not free(nlo, nhi):
                break
            lo, hi, j = nlo, nhi, j + 1
        out.append((lo, hi, i))
        i = j
    return out


def _corridor_solve(loop, z, runs, boxes):
    """The convex problem with the run samples in their boxes and both ends of every other
    segment near an obstacle on its side of the plane that separates them at ``z``
    (so the whole segment is clear of that obstacle); pairs added until it is clear."""
    from laptraj._validate import unique_sorted
    from laptraj.solvers.obstacles import _Iterate
    from laptraj.solvers.qp import Halfspaces

    n, d = z.shape
    field, clearance = loop.field, loop.clearance
    index = np.array(sorted(boxes), np.intp)
    lo = np.array([boxes[i][0] for i in index.tolist()])
    hi = np.array([boxes[i][1] for i in index.tolist()])
    eye = np.eye(d)
    box_index = np.repeat(index, 2 * d)
    box_normals = np.tile(np.concatenate([eye, -eye]), (len(index), 1))
    box_offsets = np.concatenate([lo, -hi], axis=1).ravel()
    routed = np.zeros(n - 1, dtype=bool)
    for a, b in runs:
        routed[a:b] = True
    at = _Iterate(z, 0.0, field, False, loop.margins(0.0))
    near = at.codes[(at.dist < at.margin(loop.margins(0.0))) & ~routed[at.seg]]
    y = z
    for _ in range(ROUNDS):
        _, nearest, _ = at.found(near)
        ob, seg = (part.astype(np.intp) for part in np.divmod(near, n - 1))
        normal = field.normals(nearest, ob)
        offset = field.support(normal, ob) + clearance
        rows = Halfspaces(np.concatenate([box_index, seg, seg + 1]),
                          np.concatenate([box_normals, normal, normal]),
                          np.concatenate([box_offsets, offset, offset]))
        y = _solve(loop, rows)
        found = loop.iterate(y, loop.margins(0.0), value=0.0)
        low = (found.dist < clearance) & ~routed[found.seg]
        if not low.any():
            break
        # (with every pair the solution brings near, as the loop's first linearisation
        # would take, not only those it brings within the clearance: fewer rounds)
        low = (found.dist < found.margin(loop.margins(0.0))) & ~routed[found.seg]
        at.widen((np.full(field.k, clearance + float(np.abs(y - z).max())), None))
        near = unique_sorted(np.concatenate([near, found.codes[low]]))
    return y


def _solve(loop, rows):
    """The corridor's convex problem by the banded interior-point method (its many box
    rows active at once would cost the active-set method one update each)."""
    from laptraj.errors import ConstraintError
    from laptraj.solvers.obstacles import _Infeasible
    from laptraj.solvers.qp import solve

    try:
        points, info = solve(loop.problem, rows)
    except ConstraintError:
        raise _Infeasible from None
    loop.qp_iterations += info["iterations"]
    loop.solvers[info["solver"]] = loop.solvers.get(info["solver"], 0) + 1
    return points
