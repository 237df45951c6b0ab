"""Many keep-out sets at once: the obstacles in arrays, near pairs found on a grid.

A :class:`Field` holds every obstacle of a system as arrays (the spheres'
centres and radii, the boxes' corners), so that the geometry of the obstacle
loop and of the final check runs over (segment, obstacle) *pairs* in a few
numpy passes instead of one pass per obstacle.

Only pairs that can be near matter. :meth:`Field.pairs` returns every pair
whose lower bound (the distance between the obstacle and the segment's
bounding box, as :func:`laptraj.solvers.obstacles.segment_distances` uses)
is at most a reach, exactly: with few pairs in all (up to ``DENSE``) every
pair is bounded directly, in chunks; otherwise the obstacles' bounding boxes
(grown by the reach) and the segments' are put on a uniform grid, and only
pairs sharing a cell are bounded (a box that covers more than ``SPREAD``
cells is paired with everything instead). The grid is a prefilter: a pair
within the reach always shares a cell, and every candidate is bounded
exactly. No temporary array exceeds about ``CHUNK`` numbers (8 MB) beyond
the pairs themselves.
"""

from __future__ import annotations

import numpy as np

from laptraj._validate import unique_sorted

#: Numbers in the largest temporary array of one chunk (8 MB of floats).
CHUNK = 1 << 20
#: Up to this many (segment, obstacle) pairs in all, every pair is bounded directly.
DENSE = 1 << 15
#: Up to this many obstacles, each is bounded against every segment (no grid).
FEW = 8
#: Grid cells a box may cover and still be placed on the grid.
SPREAD = 64


def _clamp(x, lo, hi):
    """``np.clip(x, lo, hi)`` for ``lo <= hi`` (two ufuncs, without clip's Python wrapper)."""
    return np.minimum(np.maximum(x, lo), hi)


def _norms(x: np.ndarray) -> np.ndarray:
    """The Euclidean norm of each row of ``x`` (P, d): ``np.linalg.norm(x, axis=-1)``
    without its Python wrapper (the same sums, the same bits)."""
    return np.sqrt(np.add.reduce(x * x, axis=1))


def obstacle_size(ob) -> float:
    """The radius of a ball around the obstacle's centre that contains it."""
    if ob.shape == "sphere":
        return float(ob.radius)
    return 0.5 * float(np.linalg.norm(ob.hi - ob.lo))


class Field:
    """The obstacles of a system as arrays (``k`` obstacles in ``d`` dimensions).

    ``centre`` (a box's middle), ``radius`` (0 for a box), ``lo``/``hi``
    (a sphere's bounding box, a box itself), ``size`` (the radius, or half
    a box's diagonal) and ``sphere`` (which are spheres), each indexed by
    obstacle.
    """

    def __init__(self, obstacles):
        self.obstacles = tuple(obstacles)
        k = len(self.obstacles)
        first = self.obstacles[0] if k else None
        d = 0 if first is None else len(first.center if first.shape == "sphere" else first.lo)
        self.k, self.d = k, d
        self.sphere = np.array([ob.shape == "sphere" for ob in self.obstacles], dtype=bool)
        self.centre, self.lo, self.hi = np.zeros((k, d)), np.zeros((k, d)), np.zeros((k, d))
        self.radius, self.size = np.zeros(k), np.zeros(k)
        for j, ob in enumerate(self.obstacles):
            if ob.shape == "sphere":
                self.centre[j], self.radius[j] = ob.center, ob.radius
                self.lo[j], self.hi[j] = ob.center - ob.radius, ob.center + ob.radius
                self.size[j] = ob.radius
            else:
                self.lo[j], self.hi[j] = ob.lo, ob.hi
                self.centre[j] = 0.5 * (ob.lo + ob.hi)
                self.size[j] = obstacle_size(ob)
        self.spheres = np.flatnonzero(self.sphere)
        self.all_spheres = bool(self.sphere.all())
        self.boxes = np.flatnonzero(~self.sphere)
        #: The obstacles' grid cells per reach (:meth:`_obstacle_grid`).
        self._grids: dict[bytes, tuple] = {}
        self._index()

    def _index(self) -> None:
        """Forget the obstacles' data as :meth:`_groups` yields it (:attr:`_one`)."""
        self._probe = np.arange(self.k + 1)
        self._ones: list[tuple] | None = None

    @property
    def _one(self) -> list[tuple]:
        """Each obstacle's data as :meth:`_groups` yields it, gathered on first use (only
        passes over few obstacles read it, obstacle by obstacle)."""
        if self._ones is None:
            self._ones = [(bool(self.sphere[j]), self.centre[j], self.radius[j], self.lo[j],
                           self.hi[j]) for j in range(self.k)]
        return self._ones

    def scaled(self, factor: float) -> Field:
        """The obstacles shrunk (``factor`` < 1) about their centres, the same order."""
        out = object.__new__(Field)
        out.__dict__.update(self.__dict__)
        out.radius, out.size = self.radius * factor, self.size * factor
        out.lo = self.centre - factor * (self.centre - self.lo)
        out.hi = self.centre + factor * (self.hi - self.centre)
        out._grids = {}
        out._index()
        return out

    def gauge(self, x, ob, clearance: float) -> np.ndarray:
        """The factor by which obstacle ``ob[j]`` (grown by ``clearance``) scaled about its
        centre reaches ``x[j]``: for a sphere ``|x - c| / (r + clearance)``; for a box the
        largest ``|x - m| / (w + clearance)`` over the axes (half-widths ``w``; a box
        grown by the clearance lies inside that one, so the factor is not too large)."""
        out = np.empty(len(ob))
        for rows, is_sphere, c, r, lo, hi in self._groups(ob):
            if is_sphere:
                out[rows] = np.linalg.norm(x[rows] - c, axis=-1) / np.maximum(
                    r + clearance, 1e-300)
            else:
                half = 0.5 * (hi - lo) + clearance
                out[rows] = np.max(np.abs(x[rows] - c) / np.maximum(half, 1e-300), axis=-1)
        return out

    # -- bounds and pairs ------------------------------------------------------------

    def _groups(self, ob, by_shape: bool = False):
        """The pairs ``ob`` (obstacle of each) in groups of one shape:
        ``(rows, sphere, centre, radius, lo, hi)``, the data either one obstacle's
        (few obstacles, ``ob`` sorted: each one's contiguous rows) or one row's each.
        ``by_shape``: one row's each always (one group per shape, for passes whose
        every operation is elementwise: the same values either way)."""
        if not by_shape and self.k <= FEW and (len(ob) < 2 or (ob[1:] >= ob[:-1]).all()):
            edges = ob.searchsorted(self._probe).tolist()
            for j, one in enumerate(self._one):
                if edges[j] < edges[j + 1]:
                    yield (slice(edges[j], edges[j + 1]), *one)
            return
        if by_shape and self.all_spheres:  # (what a sphere's passes read)
            yield slice(None), True, self.centre[ob], self.radius[ob], None, None
            return
        sphere = self.sphere[ob]
        for rows, is_sphere in ((sphere, True), (~sphere, False)):
            if rows.all():
                rows = slice(None)
            elif not rows.any():
                continue
            part = ob[rows]
            yield (rows, is_sphere, self.centre[part], self.radius[part], self.lo[part],
                   self.hi[part])

    def bounds(self, lo, hi, ob) -> np.ndarray:
        """Lower bounds of the distance of the boxes ``[lo, hi]`` (P, d) to the obstacles ``ob``.

        To a sphere: its centre's distance from the box less the radius; to
        a box: the gap between the two boxes (as
        :func:`laptraj.solvers.obstacles.segment_distances` bounds them).
        """
        out = np.empty(len(ob))
        for rows, is_sphere, c, r, olo, ohi in self._groups(ob):
            out[rows] = _bound(lo[rows], hi[rows], is_sphere, c, r, olo, ohi)
        return out

    def pairs(self, lo, hi, reach, seg_reach=None):
        """Every (segment, obstacle) pair whose lower bound is at most its reach.

        ``lo``/``hi``: the segments' bounding boxes (m, d); a pair's reach is
        ``reach[obstacle]`` (k,), or ``seg_reach[segment]`` (m,) when that is
        larger. Returns ``(segment, obstacle, bound)``, sorted by obstacle
        then segment.
        """
        m = len(lo)
        reach = np.asarray(reach, dtype=float)
        if m == 0 or self.k == 0:
            return np.zeros(0, np.intp), np.zeros(0, np.intp), np.zeros(0)
        if self.k <= FEW and seg_reach is None:
            return self._each(lo, hi, reach)
        if m * self.k <= DENSE:
            seg, ob = np.divmod(np.arange(m * self.k), self.k)
        else:
            grow = 0.0 if seg_reach is None else np.asarray(seg_reach)[:, None]
            seg, ob = self._grid_candidates(lo - grow, hi + grow, reach)
        seg, ob, bound = self._near(lo, hi, reach, seg, ob, seg_reach)
        order = np.argsort(ob * m + seg, kind="stable")
        return seg[order], ob[order], bound[order]

    def _near(self, lo, hi, reach, seg, ob, seg_reach=None):
        """The candidate pairs whose bound is within the reach, in chunks."""
        step = max(1, CHUNK // (4 * self.d))
        found = []
        for start in range(0, len(seg), step):
            s, o = seg[start:start + step], ob[start:start + step]
            bound = self.bounds(lo[s], hi[s], o)
            near = bound <= (reach[o] if seg_reach is None else np.maximum(reach[o],
                                                                            seg_reach[s]))
            found.append((s[near], o[near], bound[near]))
        if not found:
            return np.zeros(0, np.intp), np.zeros(0, np.intp), np.zeros(0)
        seg, ob, bound = (np.concatenate(part) for part in zip(*found, strict=True))
        return seg, ob, bound

    def _each(self, lo, hi, reach):
        """:meth:`pairs` obstacle by obstacle, each against every segment (in up to
        three dimensions on the boxes' coordinates as rows, :func:`_bound_rows`)."""
        found = []
        rows = (np.ascontiguousarray(lo.T), np.ascontiguousarray(hi.T)) \
            if 0 < self.d <= 3 else None
        for j, one in enumerate(self._one):
            bound = _bound(lo, hi, *one) if rows is None else _bound_rows(*rows, *one)
            seg = (bound <= reach[j]).nonzero()[0]
            found.append((seg, np.full(len(seg), j, np.intp), bound[seg]))
        seg, ob, bound = (np.concatenate(part) for part in zip(*found, strict=True))
        return seg, ob, bound

    def _grid_candidates(self, lo, hi, reach):
        """Pairs sharing a grid cell, plus every pair of a box too big for the grid
        (each candidate once, sorted by obstacle then segment).

        The obstacles' cells are found once per reach and cell side
        (:meth:`_obstacle_grid`); the segments' boxes are clamped to the grid
        (the obstacles' boxes grown by the reach, so a box that meets one of
        them keeps meeting it) and looked up in the obstacles' sorted keys."""
        m, d = lo.shape
        grid = self._obstacle_grid(reach, _median(_widest(lo, hi)))
        origin, top, h, stride, o_keys, o_items, o_big, starts = grid
        s_keys, s_items, s_long = _cells(_clamp(lo, origin, top), _clamp(hi, origin, top),
                                         origin, h, stride)
        if starts is not None:
            left = starts[s_keys]
            count = starts[s_keys + 1] - left
        else:
            left = np.searchsorted(o_keys, s_keys, "left")
            count = np.searchsorted(o_keys, s_keys, "right") - left
        rep = np.repeat(np.arange(len(s_keys)), count)
        pos = np.arange(len(rep)) - np.repeat(np.cumsum(count) - count, count) \
            + np.repeat(left, count)
        seg, ob = [s_items[rep]], [o_items[pos]]
        if len(o_big):
            seg.append(np.tile(np.arange(m), len(o_big)))
            ob.append(np.repeat(o_big, m))
        if len(s_long):
            seg.append(np.repeat(s_long, self.k))
            ob.append(np.tile(np.arange(self.k), len(s_long)))
        codes = unique_sorted(np.concatenate(ob).astype(np.int64) * m + np.concatenate(seg))
        ob_all, seg_all = np.divmod(codes, m)
        return seg_all.astype(np.intp), ob_all.astype(np.intp)

    def _obstacle_grid(self, reach, seg_size: float):
        """The obstacles' boxes grown by ``reach`` on a uniform grid: ``(origin, top, h,
        stride, keys, items, too_big, starts)``, the keys sorted (``starts``: each cell's
        first key, or None for a grid of many more cells than keys); kept per reach and
        cell side.

        The side is the obstacles' median box size, doubled until it is at least the
        segments' median box size ``seg_size`` (so few sides occur)."""
        grids = self._grids
        key = reach.tobytes()
        kept = grids.get(key)
        if kept is None:
            olo, ohi = self.lo - reach[:, None], self.hi + reach[:, None]
            base = max(float(np.median(np.max(ohi - olo, axis=1))), 1e-300)
            if len(grids) >= 8:
                grids.pop(next(iter(grids)))
            kept = grids[key] = (olo, ohi, base, {})
        olo, ohi, base, levels = kept
        ratio = seg_size / base
        level = 0 if not ratio > 1.0 else 64 if ratio >= 2.0**64 else int(np.ceil(np.log2(ratio)))
        found = levels.get(level)
        if found is not None:
            return found
        d = self.d
        origin, top = olo.min(axis=0), ohi.max(axis=0)
        span = float(np.max(top - origin))
        h = max(base * 2.0**level, span / 2.0 ** (60 // d - 1), 1e-300)
        ncell = np.floor((top - origin) / h).astype(np.int64) + 1
        stride = np.concatenate([[1], np.cumprod(ncell[:-1])]).astype(np.int64)
        o_keys, o_items, o_big = _cells(olo, ohi, origin, h, stride)
        order = np.argsort(o_keys, kind="stable")
        o_keys = o_keys[order]
        cells = int(np.prod(ncell))
        # each cell's first key (a table of the cells, where it is not much larger than
        # the keys: one lookup per segment cell instead of two binary searches)
        starts = np.searchsorted(o_keys, np.arange(cells + 1)) \
            if cells <= 8 * len(o_keys) + 1024 else None
        found = levels[level] = (origin, top, h, stride, o_keys, o_items[order], o_big, starts)
        return found

    # -- exact geometry of pairs --------------------------------------------------------

    def exact(self, p0, p1, ob):
        """Exact signed distance, nearest point and ``t`` of the segments ``p0 -> p1`` (P, d)
        to the obstacles ``ob`` (P,), pair by pair (see
        :func:`laptraj.solvers.obstacles.segment_distances`)."""
        from laptraj.solvers.obstacles import _box_segment_t

        e = p1 - p0
        t = np.empty(len(ob))
        step = max(1, CHUNK // max(2 * self.d * (2 * self.d + 1), 1))
        for rows, is_sphere, c, _, lo, hi in self._groups(ob, self.all_spheres):
            if is_sphere:
                es = e[rows]
                ee = np.einsum("ij,ij->i", es, es)
                t[rows] = _clamp(np.einsum("ij,ij->i", c - p0[rows], es)
                                 / np.where(ee > 0, ee, 1.0), 0.0, 1.0)
                continue
            if lo.ndim == 1 and isinstance(rows, slice) and rows.stop - rows.start <= step:
                t[rows] = _box_segment_t(p0[rows], e[rows], lo, hi)  # one box, one chunk
                continue
            idx = np.arange(len(ob))[rows]
            shape = (len(idx), self.d)
            lo, hi = np.broadcast_to(lo, shape), np.broadcast_to(hi, shape)
            for start in range(0, len(idx), step):
                part = idx[start:start + step]
                t[part] = _box_segment_t(p0[part], e[part], lo[start:start + step],
                                         hi[start:start + step])
        nearest = p0 + t[:, None] * e
        return self.distance(nearest, ob), nearest, t

    def distance(self, x, ob) -> np.ndarray:
        """Signed distance of each point ``x`` (P, d) to its obstacle ``ob`` (P,)."""
        out = np.empty(len(ob))
        for rows, is_sphere, c, r, lo, hi in self._groups(ob, True):
            if is_sphere:
                out[rows] = _norms(x[rows] - c) - r
                continue
            below, above = lo - x[rows], x[rows] - hi
            outside = _norms(np.maximum(np.maximum(below, above), 0.0))
            depth = np.min(np.minimum(-below, -above), axis=-1)
            out[rows] = np.where(outside > 0, outside, -np.maximum(depth, 0.0))
        return out

    def normals(self, x, ob) -> np.ndarray:
        """Unit vectors from each obstacle's nearest point towards ``x`` (0 at a centre/inside)."""
        toward = np.empty_like(x)
        for rows, is_sphere, c, _, lo, hi in self._groups(ob, True):
            toward[rows] = x[rows] - c if is_sphere else x[rows] - _clamp(x[rows], lo, hi)
        length = _norms(toward)
        ok = length > 1e-12 * np.maximum(self.size[ob], 1e-300)
        if ok.all():
            return toward / length[:, None]
        out = np.zeros_like(toward)
        out[ok] = toward[ok] / length[ok, None]
        return out

    def support(self, normal, ob) -> np.ndarray:
        """``max over obstacle ob[j] of normal[j] . x`` for unit normals (P, d)."""
        out = np.empty(len(ob))
        size = _norms(normal) if self.all_spheres else None  # (each row's own)
        for rows, is_sphere, c, r, lo, hi in self._groups(ob):
            nrm = normal[rows]
            if is_sphere:
                out[rows] = (nrm @ c if c.ndim == 1 else np.einsum("ij,ij->i", nrm, c)) \
                    + r * (_norms(nrm) if size is None else size[rows])
            else:
                out[rows] = np.sum(np.maximum(nrm * lo, nrm * hi), axis=-1)
        return out


    def gaps(self, i, j) -> np.ndarray:
        """Distance between the bodies of obstacles ``i`` and ``j`` (0 when they meet;
        arrays of obstacle indices)."""
        out = np.empty(len(i))
        si, sj = self.sphere[i], self.sphere[j]
        both = si & sj
        delta = self.centre[i[both]] - self.centre[j[both]]
        out[both] = np.linalg.norm(delta, axis=1) - self.radius[i[both]] - self.radius[j[both]]
        mixed = si ^ sj
        s, b = np.where(si, i, j)[mixed], np.where(si, j, i)[mixed]
        out[mixed] = self.distance(self.centre[s], b) - self.radius[s]
        boxes = ~si & ~sj
        gap = np.maximum(np.maximum(self.lo[i[boxes]] - self.hi[j[boxes]],
                                    self.lo[j[boxes]] - self.hi[i[boxes]]), 0.0)
        out[boxes] = np.linalg.norm(gap, axis=1)
        return np.maximum(out, 0.0)

    def clusters(self, seeds, among, clearance: float):
        """Obstacles too close to pass between, grouped: ``(label, size)`` (k,) each.

        Two obstacles of ``among`` are joined when their bodies come within
        ``2 clearance`` plus a quarter of the smaller one's size; the groups
        are the connected components that hold an obstacle of ``seeds``
        (the others keep size 1). ``label`` is an obstacle index per group.
        """
        label = np.arange(self.k)
        size = np.ones(self.k, np.intp)
        members = unique_sorted(among)
        if len(members) < 2:
            return label, size
        grow = 2.0 * clearance + 0.25 * self.size[members]
        a, b, _ = self.pairs(self.lo[members] - grow[:, None], self.hi[members] + grow[:, None],
                             np.zeros(self.k))
        a = members[a]
        keep = (a != b) & np.isin(b, members)
        a, b = a[keep], b[keep]
        near = self.gaps(a, b) <= 2.0 * clearance + 0.25 * np.minimum(self.size[a], self.size[b])
        a, b = a[near], b[near]
        while len(a):
            new = label.copy()
            np.minimum.at(new, a, label[b])
            np.minimum.at(new, b, label[a])
            new = new[new]
            if np.array_equal(new, label):
                break
            label = new
        counts = np.bincount(label, minlength=self.k)
        size = counts[label]
        keep = np.isin(label, label[seeds])
        return np.where(keep, label, np.arange(self.k)), np.where(keep, size, 1)


def _bound(lo, hi, is_sphere, c, r, olo, ohi) -> np.ndarray:
    """:meth:`Field.bounds` of the boxes ``[lo, hi]`` to one obstacle (or one each)."""
    if is_sphere:
        gap = np.maximum(np.maximum(lo - c, c - hi), 0.0)
        return np.sqrt(np.einsum("ij,ij->i", gap, gap)) - r
    gap = np.maximum(np.maximum(lo - ohi, olo - hi), 0.0)
    return np.sqrt(np.einsum("ij,ij->i", gap, gap))


def _bound_rows(lo, hi, is_sphere, c, r, olo, ohi) -> np.ndarray:
    """:func:`_bound` of the boxes given by coordinate rows ``lo``, ``hi`` (d, P), d <= 3,
    to one obstacle: the same values, bit for bit.

    A row-major (P, d) array against one obstacle's (d,) coordinates runs
    numpy's loops d elements at a time; on rows each pass spans all P boxes.
    The squares are summed in the order ``np.einsum("ij,ij->i")`` sums d <= 3
    terms (the first and the third, then the second: :func:`_row_sums`).
    """
    if is_sphere:
        c = c[:, None]
        gap = np.maximum(np.maximum(lo - c, c - hi), 0.0)
    else:
        gap = np.maximum(np.maximum(lo - ohi[:, None], olo[:, None] - hi), 0.0)
    np.multiply(gap, gap, out=gap)
    out = np.sqrt(_row_sums(gap))
    return out - r if is_sphere else out


def _row_sums(x: np.ndarray) -> np.ndarray:
    """The column sums of ``x`` (d, P), d <= 3, rounded as ``np.einsum("ij,ij->i")`` rounds
    the same sums of a (P, d) array's rows: ``(x0 + x2) + x1`` in three dimensions."""
    if len(x) == 3:
        return (x[0] + x[2]) + x[1]
    return x[0] + x[1] if len(x) == 2 else x[0].copy()


def _cells(lo, hi, origin, h, stride):
    """Grid cells covered by the boxes ``[lo, hi]``: ``(keys, items, too_big)``.

    On the coordinates as columns (numpy's reductions over a short second axis run
    d elements at a time); a box in one cell each, its key directly."""
    d = lo.shape[1]
    a = np.floor((lo - origin) / h).astype(np.int64)
    ext = np.floor((hi - origin) / h).astype(np.int64) - a + 1
    first = [a[:, j] for j in range(d)]
    width = [ext[:, j] for j in range(d)]
    count = width[0].copy()
    for j in range(1, d):
        count *= width[j]
    small = count <= SPREAD
    if small.all():
        items = np.arange(len(count))
    else:
        items = np.flatnonzero(small)
        first, width, count = [c[small] for c in first], [c[small] for c in width], count[small]
    big = np.flatnonzero(~small)
    if (count == 1).all():
        keys = first[0] * stride[0]
        for j in range(1, d):
            keys += first[j] * stride[j]
        return keys, items, big
    rep = np.repeat(np.arange(len(items)), count)
    local = np.arange(len(rep)) - np.repeat(np.cumsum(count) - count, count)
    keys = np.zeros(len(rep), np.int64)
    for j in range(d):
        e = width[j][rep]
        keys += (first[j][rep] + local % e) * stride[j]
        local //= e
    return keys, items[rep], big


def _widest(lo, hi) -> np.ndarray:
    """``np.max(hi - lo, axis=1)`` on the coordinates as columns (the same values)."""
    span = hi - lo
    out = span[:, 0].copy()
    for j in range(1, span.shape[1]):
        np.maximum(out, span[:, j], out=out)
    return out


def _median(x: np.ndarray) -> float:
    """The upper median of ``x`` (one partition; a cell size only, not a statistic)."""
    half = len(x) // 2
    return float(np.partition(x, half)[half])


_FIELDS: dict[int, tuple] = {}


def field_of(obstacles) -> Field:
    """The :class:`Field` of a tuple of obstacles, built once per tuple (a few kept)."""
    key = id(obstacles)
    found = _FIELDS.get(key)
    if found is not None and found[0] is obstacles:
        return found[1]
    built = Field(obstacles)
    if isinstance(obstacles, tuple):
        if len(_FIELDS) >= 8:
            _FIELDS.pop(next(iter(_FIELDS)))
        _FIELDS[key] = (obstacles, built)
    return built
