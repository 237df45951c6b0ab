"""The canonical constraint form every kind compiles to.

A :class:`System` (also known as :class:`Resolved`) holds, for one
trajectory of ``n`` samples in ``d`` coordinates:

- **equality rows**: ``indices``, ``targets``, ``weights``, ``align_mask``
  (sample ``i`` goes exactly to its target, or softly with a weight);
- **per-sample convex blocks**: ``balls`` (``||p_i - c|| <= r``),
  ``regions`` (``lo <= p_i <= hi``), ``directions`` (``p_{i+1} - p_i`` a
  non-negative multiple of a unit vector ``u``);
- **path-wide sets**: ``bounds`` (every sample inside a box) and
  ``obstacles`` (keep-out spheres and boxes, with ``clearance``);
- **flags**: ``closed`` (the path is a loop);
- ``extra``: data of kinds without a canonical block (by kind name).

``kinds`` names every kind present; a stage lists the kinds it supports
(:attr:`laptraj.stages.base.Stage.supports`) and the pipeline refuses the
others with an error naming the stage and the kind.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from laptraj._records import record

#: Kind names of the canonical blocks.
POSITION = "position"
BALL = "ball"
REGION = "region"
DIRECTION = "direction"
BOUNDS = "bounds"
OBSTACLE = "obstacle"
CLOSED = "closed"
#: Every kind of the canonical form.
CANONICAL_KINDS = frozenset({POSITION, BALL, REGION, DIRECTION, BOUNDS, OBSTACLE, CLOSED})
#: The kinds beyond exact position targets that the convex/obstacle solvers handle.
GEOMETRIC_KINDS = CANONICAL_KINDS - {POSITION}


@record(frozen=True)
class Ball:
    """Sample ``index`` within ``radius`` of ``center``."""

    index: int
    center: np.ndarray
    radius: float
    where: str


@record(frozen=True)
class Box:
    """A box ``lo <= p <= hi``: a region of sample ``index``, or the bounds (index -1)."""

    index: int
    lo: np.ndarray
    hi: np.ndarray
    where: str


@record(frozen=True)
class Direction:
    """``p[index+1] - p[index]`` is a non-negative multiple of the unit vector ``unit``."""

    index: int
    unit: np.ndarray
    where: str

    def angle(self, step: np.ndarray) -> float:
        """The angle (rad) between ``step`` and ``unit``; 0 for a step of length 0."""
        if not np.any(step):
            return 0.0
        along = float(step @ self.unit)
        return math.atan2(float(np.linalg.norm(step - along * self.unit)), along)


@record(frozen=True)
class Obstacle:
    """A keep-out set: a sphere (``center``, ``radius``) or a box (``lo``, ``hi``)."""

    shape: str
    where: str
    center: np.ndarray | None = None
    radius: float = 0.0
    lo: np.ndarray | None = None
    hi: np.ndarray | None = None

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance of each point ``(m, d)`` to the set (negative inside)."""
        points = np.asarray(points, dtype=float)
        if self.shape == "sphere":
            return np.linalg.norm(points - self.center, axis=-1) - self.radius
        below, above = self.lo - points, points - self.hi
        outside = np.linalg.norm(np.maximum(np.maximum(below, above), 0.0), axis=-1)
        depth = np.min(np.minimum(-below, -above), axis=-1)
        return np.where(outside > 0, outside, -np.maximum(depth, 0.0))

    def support(self, normal: np.ndarray) -> np.ndarray:
        """``max over the set of normal . x`` for unit normals ``(m, d)``."""
        normal = np.asarray(normal, dtype=float)
        if self.shape == "sphere":
            return normal @ self.center + self.radius * np.linalg.norm(normal, axis=-1)
        return np.sum(np.maximum(normal * self.lo, normal * self.hi), axis=-1)

    def farthest(self, lo: np.ndarray, hi: np.ndarray) -> float:
        """Largest signed distance of a point of the box ``[lo, hi]`` to the set.

        The distance to a convex set is convex, so its maximum over a box is at
        a corner; for a sphere and for a box both separate by coordinate.
        """
        if self.shape == "sphere":
            corner = np.where(np.abs(lo - self.center) > np.abs(hi - self.center), lo, hi)
        else:
            assert self.lo is not None and self.hi is not None  # a box has both
            mid = 0.5 * (self.lo + self.hi)
            corner = np.where(np.abs(lo - mid) > np.abs(hi - mid), lo, hi)
        return float(self.distance(corner[None])[0])


@record(frozen=True)
class System:
    """Constraints as arrays for one trajectory (the canonical form).

    Attributes
    ----------
    indices : ndarray of int, shape (k,)
        Sorted, unique, non-negative sample indices of the equality rows.
    targets : ndarray, shape (k, d)
    weights : ndarray, shape (k,)
    align_mask : ndarray of bool, shape (k,)
    balls, regions, directions : tuple
        Per-sample convex blocks (:class:`Ball`, :class:`Box`, :class:`Direction`).
    bounds : Box or None
        Every sample stays inside.
    obstacles : tuple of Obstacle
        Keep-out sets; every sample and segment keeps ``clearance`` from each.
    clearance : float
    closed : bool
        The path is a loop: the first and the last sample are neighbours.
    extra : mapping
        Data of kinds without a canonical block, by kind name.
    kinds : frozenset of str
        Every kind present.
    """

    indices: np.ndarray
    targets: np.ndarray
    weights: np.ndarray
    align_mask: np.ndarray
    balls: tuple[Ball, ...] = ()
    regions: tuple[Box, ...] = ()
    directions: tuple[Direction, ...] = ()
    bounds: Box | None = None
    obstacles: tuple[Obstacle, ...] = ()
    clearance: float = 0.0
    closed: bool = False
    extra: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    kinds: frozenset[str] = dataclasses.field(default=None)  # type: ignore[arg-type]
    #: Which tolerance balls (in ``balls``' order) ``align`` fits their centres of; all when
    #: None (an ``align`` list of samples chooses among them too).
    ball_align_mask: tuple[bool, ...] | None = None

    def __post_init__(self) -> None:
        if self.kinds is None:
            object.__setattr__(self, "kinds", self._present())

    def _present(self) -> frozenset[str]:
        found = set(self.extra)
        for name, present in ((POSITION, len(self.indices)), (BALL, self.balls),
                              (REGION, self.regions), (DIRECTION, self.directions),
                              (BOUNDS, self.bounds is not None), (OBSTACLE, self.obstacles),
                              (CLOSED, self.closed)):
            if present:
                found.add(name)
        return frozenset(found)

    @property
    def equality_only(self) -> bool:
        """Only equality rows (the path of earlier versions)."""
        return self.kinds <= {POSITION}

    @property
    def count(self) -> int:
        """Number of constraints of any kind (0: none)."""
        return (len(self.indices) + len(self.balls) + len(self.regions) + len(self.directions)
                + (self.bounds is not None) + len(self.obstacles) + len(self.extra)
                + self.closed)

    def align_targets(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Samples, targets and weights ``align`` fits: equality targets (those in
        ``align_mask``) and the centres of tolerance balls."""
        idx = self.indices[self.align_mask]
        tg = self.targets[self.align_mask]
        w = self.weights[self.align_mask]
        balls = self.balls if self.ball_align_mask is None else tuple(
            b for b, kept in zip(self.balls, self.ball_align_mask, strict=True) if kept)
        if balls:
            bi = np.array([b.index for b in balls], dtype=np.intp)
            bc = np.array([b.center for b in balls], dtype=float)
            idx = np.concatenate([idx, bi])
            tg = np.concatenate([tg, bc.reshape(len(bi), tg.shape[1])])
            w = np.concatenate([w, np.ones(len(bi))])
        return idx, tg, w


#: The name earlier versions used; the same class.
Resolved = System


class Builder:
    """Collects what the kinds compile while resolving; :meth:`build` makes the System."""

    def __init__(self, n: int, d: int) -> None:
        self.n, self.d = n, d
        self.equalities: dict[int, tuple[np.ndarray, float, str]] = {}
        self.balls: list[Ball] = []
        self.regions: list[Box] = []
        self.directions: list[Direction] = []
        self.bounds: Box | None = None
        self.obstacles: list[Obstacle] = []
        self.clearance = 0.0
        self.closed = False
        self.extra: dict[str, Any] = {}

    def build(self, align_mask_of, ball_align_mask=None) -> System:
        """The System; ``align_mask_of(indices)`` gives the alignment mask (and
        ``ball_align_mask`` the balls' one, all when None)."""
        d = self.d
        indices = np.array(sorted(self.equalities), dtype=np.intp)
        targets = np.array([self.equalities[i][0] for i in indices], dtype=float)
        targets = targets.reshape(len(indices), d)
        weights = np.array([self.equalities[i][1] for i in indices], dtype=float)
        return System(indices, targets, weights, align_mask_of(indices), tuple(self.balls),
                      tuple(self.regions), tuple(self.directions), self.bounds,
                      tuple(self.obstacles), self.clearance, self.closed, dict(self.extra),
                      ball_align_mask=ball_align_mask)
