"""A first path clear of many obstacles: a homotopy on their sizes.

The obstacle loop linearises the obstacles at its iterate. Linearised at a
path that runs deep through several obstacles close together, the
half-spaces of neighbouring samples can contradict each other (two
overlapping discs push the same sample to opposite sides) or meet only far
away. Linearised at a path that is *clear*, they cannot: the path itself
meets every one of them. :func:`restore` therefore finds a clear path first
(the obstacle loop then keeps its iterates clear, see
:mod:`laptraj.solvers.obstacles`).

Every obstacle is scaled about its centre (with the clearance) by a factor
``lambda``: at the largest factor the current path ``z`` keeps clear of
(:func:`clear_scale`), the path is clear; the obstacles are grown to a
larger factor, linearised at ``z`` (tangent half-spaces, sides from where
``z`` lies) and the convex problem solved again. A solution clear at a
larger factor replaces ``z``; otherwise the growth is halved. The
obstacles push the path aside the way it already passes them, so
neighbouring samples keep one side. At full size the path is clear. If the
growth cannot continue (the path is pinched between obstacles that close
in on it from both sides, or a held sample or convex constraint stops it),
the stretches that are not clear are routed around the obstacles through
free cells (:func:`laptraj.solvers.obstacle_route.reroute`, from the
convex optimum, then from the homotopy's path); when that finds no clear
path either, one error names the obstacle and the sample that stop the
homotopy, distinct from the convex constraints being infeasible (those are
solved first).
"""

from __future__ import annotations

import numpy as np

from laptraj.errors import ConstraintError

#: Largest number of convex solves of the homotopy.
MAX_SOLVES = 80
#: Smallest growth of the factor tried before giving up.
MIN_GROWTH = 1e-4


def clear_scale(loop, points) -> tuple[float, int, int]:
    """``(factor, obstacle, segment)``: the largest factor (at most 1) at which the path
    keeps clear of every scaled obstacle, and the pair that limits it (-1 when none)."""
    found = loop.iterate(points, (np.full(loop.field.k, loop.clearance), None), value=0.0)
    low = found.dist < loop.clearance
    if not low.any():
        return 1.0, -1, -1
    ob, near = found.ob[low], found.nearest[low]
    gauge = loop.field.gauge(near, ob, loop.clearance)
    j = int(np.argmin(gauge))
    return float(min(max(gauge[j], 0.0), 1.0)), int(ob[j]), int(found.seg[low][j])


def restore(loop, start):
    """A clear path from ``start`` (an ``_Iterate`` meeting the convex constraints)."""
    from laptraj.solvers.obstacles import _Infeasible, _Iterate, _linearise_pairs

    z = start.points
    lam, k, seg = clear_scale(loop, z)
    growth = 1.0 - lam
    moves = np.full(len(z), growth * float(loop.field.size.max()))
    jumped = False
    # whether the growth to full size (1 - lam) failed from this z: the jump below
    # would then solve the same problems again
    tried_full = False
    for _ in range(MAX_SOLVES):
        if lam >= 1.0:
            break
        target = min(1.0, lam + growth)
        field = loop.field.scaled(target)
        clearance = loop.clearance * target
        reach = _reach(loop, field, clearance, moves)
        at = _Iterate(z, 0.0, field, loop.closed, reach)
        near = at.codes[at.dist < at.margin(reach)]
        try:
            y = loop.solve(_linearise_pairs(z, field, clearance, near, at.found(near),
                                            loop.closed))
        except _Infeasible:
            y = None
        if y is not None:
            lam_y, k_y, seg_y = clear_scale(loop, y)
            if lam_y > lam:
                moves = np.abs(y - z).max(axis=1)
                z, lam, k, seg = y, lam_y, k_y, seg_y
                growth = min(2.0 * growth, 1.0 - lam) if lam < 1.0 else growth
                tried_full = False
                continue
        tried_full |= growth == 1.0 - lam
        growth *= 0.5
        if growth < MIN_GROWTH:
            if jumped or tried_full:
                break
            # Pinched: the obstacles at full size, linearised here, push each
            # crossing of a cluster to one side (see _cluster_sides).
            jumped, growth = True, 1.0 - lam
    if lam < 1.0:
        # Pinched (no clear path in this homotopy class near here): a route
        # of free cells around the obstacles that close in on the path.
        from laptraj.solvers.obstacle_route import reroute

        for base in (start.points, z):
            y = reroute(loop, base)
            if y is not None:
                z, loop.rerouted = y, True
                break
        else:
            raise ConstraintError(_blocked(loop, k, seg, lam))
    return loop.iterate(z, loop.margins(0.0))


def _reach(loop, field, clearance, moves):
    """The pairs linearised at the homotopy's path: as the loop's margins, scaled."""
    from laptraj.solvers.obstacles import MARGIN, _segment_ends

    ends = _segment_ends(moves[:, None], loop.closed)
    return clearance + MARGIN * field.size, clearance + 4.0 * np.maximum(ends[0], ends[1])[:, 0]


def _blocked(loop, k: int, seg: int, lam: float) -> str:
    """The error of a homotopy that cannot grow the obstacles to full size."""
    where = loop.field.obstacles[k].where if k >= 0 else "an obstacle"
    n = len(loop.problem.reference)
    return (f"{where}: no path clear of every obstacle was found near the edit: the path "
            f"could be kept clear of the obstacles only at {100 * lam:.3g} % of their size "
            f"(this one stops it at segment {seg}-{(seg + 1) % n}, pushed against it from both "
            "sides or held by another constraint); the convex constraints alone can be met")
