"""Checking a result against every constraint of a system.

The tolerances are the guarantees laptraj makes: tolerance balls, regions
and bounds to 1e-9 of their size, directions to 1e-9 rad, and a clearance of
at least ``clearance`` minus 1e-9 of the obstacle's size for every sample and
every segment between consecutive samples. Equality rows are the stages'
own business (exact for hard constraints; soft ones are not met exactly).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from laptraj._records import record
from laptraj.errors import ConstraintError

#: Relative slack of every check.
RELATIVE = 1e-9


@record(frozen=True)
class Violation:
    """The worst miss of one kind: ``amount`` beyond the allowed, at ``sample``."""

    kind: str
    amount: float
    sample: int
    where: str
    what: str
    #: How much of ``amount`` the guarantee allows.
    slack: float = 0.0


def worst(system, points: np.ndarray) -> dict[str, Violation]:
    """The largest violation of each kind present (amount <= 0: met), by kind."""
    points = np.asarray(points, dtype=float)
    out: dict[str, Violation] = {}
    for measure in (_balls, _boxes, _directions, _obstacles):
        for v in measure(system, points):
            if v.kind not in out or v.amount - v.slack > out[v.kind].amount - out[v.kind].slack:
                out[v.kind] = v
    return out


def _balls(system, points: np.ndarray) -> Iterator[Violation]:
    for ball in system.balls:
        miss = float(np.linalg.norm(points[ball.index] - ball.center)) - ball.radius
        yield Violation("ball", miss, ball.index, ball.where,
                        f"is {miss:.3g} outside its tolerance {ball.radius:g}",
                        RELATIVE * ball.radius)


def _boxes(system, points: np.ndarray) -> Iterator[Violation]:
    boxes = [("region", r, np.array([r.index])) for r in system.regions]
    if system.bounds is not None:
        boxes.append(("bounds", system.bounds, np.arange(len(points))))
    for kind, box, idx in boxes:
        p = points[idx]
        miss = np.maximum(box.lo - p, p - box.hi).max(axis=1)
        k = int(np.argmax(miss))
        size = float(np.max(box.hi - box.lo))
        size = size if size > 0 else max(float(np.max(np.abs(box.hi))), 1.0)
        yield Violation(kind, float(miss[k]), int(idx[k]), box.where,
                        f"is {float(miss[k]):.3g} outside the {kind}", RELATIVE * size)


def _directions(system, points: np.ndarray) -> Iterator[Violation]:
    n = len(points)
    for dr in system.directions:
        angle = dr.angle(points[(dr.index + 1) % n] - points[dr.index])
        yield Violation("direction", angle, dr.index, dr.where,
                        f"leaves at {angle:.3g} rad from its direction", RELATIVE)


def _obstacles(system, points: np.ndarray) -> Iterator[Violation]:
    """The obstacle whose clearance is shortest beyond its slack (one violation).

    Only the obstacles nearest to the path are measured exactly
    (:func:`laptraj.solvers.obstacles.closest`): the one short by the most
    beyond its slack is within the largest slack of the nearest one.
    """
    n = len(points)
    if not (system.obstacles and n):
        return
    from laptraj.solvers.obstacle_field import field_of
    from laptraj.solvers.obstacles import closest

    size = field_of(system.obstacles).size
    slack = RELATIVE * np.maximum(system.clearance, size)
    ob, dist, seg = closest(points, system.obstacles, system.closed,
                            within=2.0 * float(slack.max()), start=system.clearance)
    excess = system.clearance - dist - slack[ob]
    j = int(np.argmax(excess))
    k, dist_k, miss = int(seg[j]), float(dist[j]), float(system.clearance - dist[j])
    where = system.obstacles[int(ob[j])].where
    yield Violation("obstacle", miss, k, where,
                    f"segment {k}-{(k + 1) % n} comes within {dist_k:.6g} of it "
                    f"(clearance {system.clearance:g}, short by {miss:.3g})",
                    float(slack[ob[j]]))


def check_result(system, points: np.ndarray, stage: str | None = None) -> None:
    """Raise ConstraintError naming the constraint, the sample and the amount."""
    from laptraj.constraints.system import GEOMETRIC_KINDS

    if system is None or not system.kinds & GEOMETRIC_KINDS:
        return
    for v in worst(system, points).values():
        if v.amount > v.slack:
            by = f" after stage {stage!r}" if stage else ""
            raise ConstraintError(f"{v.where}: sample {v.sample} {v.what}{by}; "
                                  "nothing was written")


#: The keys :func:`constraint_metrics` may add to ``laptraj metrics``.
METRIC_KEYS = {
    "clearance_min": "smallest distance of a sample or segment to an obstacle",
    "violation_ball": "largest distance of a sample outside its tolerance ball (0: none)",
    "violation_region": "largest distance of a sample outside its region (0: none)",
    "violation_bounds": "largest distance of a sample outside the bounds (0: none)",
    "violation_direction": "largest angle (rad) between a direction and the path there",
    "violation_obstacle": "largest shortfall of the clearance (0: none)",
}


def constraint_metrics(system, points: np.ndarray, same_samples: bool = True) -> dict:
    """Smallest clearance and the largest violation of each kind present.

    With ``same_samples`` False (a result with another sample count, such as
    a retimed output) only the path-wide kinds (obstacles, bounds) are
    measured; the per-sample ones need the samples they name.
    """
    from laptraj.solvers.obstacles import closest

    points = np.asarray(points, dtype=float)
    if not same_samples:
        import dataclasses

        system = dataclasses.replace(system, balls=(), regions=(), directions=())
    out: dict = {}
    if system.obstacles:
        out["clearance_min"] = float(closest(points, system.obstacles, system.closed,
                                             start=system.clearance)[1].min())
    for kind, v in sorted(worst(system, points).items()):
        out[f"violation_{kind}"] = max(float(v.amount), 0.0)
    return out
