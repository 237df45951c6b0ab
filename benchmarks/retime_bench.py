"""The ``retime`` section: quintic and toppra time parameterization.

Path at every n: a LASA demonstration (the ``arap`` section's demo) resampled
to n samples by a cubic spline over the sample index and scaled by
``SCALE`` (a span of about 0.4). Settings: quintic over ``DURATION`` s;
toppra with ``vmax = VMAX`` and ``amax = AMAX`` on every axis; output every
``DT`` s.

Beside ``laptraj.retime(..., method="toppra")``, the same toppra problem
built directly in the benchmark: ``SplineInterpolator`` over the cumulative
arc length of the samples, the same per-axis velocity and acceleration
constraints, the gridpoints laptraj starts from (every sample, each interval
split in two, at least 1000 points), ``ParametrizeConstAccel``, and
``compute_trajectory()``; then, as a second figure, that trajectory sampled
every ``DT`` s (positions, velocities, accelerations) through toppra's own
evaluation. "Overhead" is laptraj's time minus the direct call's, relative
to the direct call. laptraj also checks the sampled output against the
limits and re-solves (finer grid, or a uniform time stretch) when it
exceeds them by more than 1%: the table shows how many toppra solves it
made and how far the direct call's output exceeds the acceleration limit.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Sequence

import numpy as np

from benchmarks.common import Column, Section, check, ratio, time_call

NAME = "retime"
TITLE = "retime: quintic and toppra, LASA demo path (d = 2)"
SCALE = 0.01
DURATION = 10.0
VMAX, AMAX = 0.5, 2.0
DT = 0.01
DENSE = 20_000  # samples over the duration when measuring peak accelerations
FULL_SIZES = (1_000, 10_000)
QUINTIC_ONLY_SIZES = (100_000,)

COLUMNS = [
    Column("n", "n", "int"),
    Column("method", "method"),
    Column("time", "time median [min, max] xreps", "timing"),
    Column("rows", "out rows", "int"),
    Column("duration", "duration s", "float"),
    Column("toppra_solves", "toppra solves", "int"),
    Column("peak_accel", "max|a|/amax dense", "float"),
    Column("overhead", "overhead vs direct", "pct"),
]


def path(n: int) -> np.ndarray:
    """The retimed path: shape (n, 2)."""
    from scipy.interpolate import CubicSpline

    from benchmarks.arap_bench import DEMO, SHAPE
    from tests.lasa import lasa_demo

    demo, _ = lasa_demo(SHAPE, DEMO)
    resampled = CubicSpline(np.arange(len(demo)), demo)(np.linspace(0, len(demo) - 1, n))
    return SCALE * resampled


def direct_toppra(points: np.ndarray):
    """The same toppra problem, built and solved directly; returns toppra's trajectory."""
    import toppra
    import toppra.algorithm
    import toppra.constraint

    d = points.shape[1]
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))]
    per = max(2, -(-999 // (len(s) - 1)))
    grid = np.r_[(s[:-1, None] + np.diff(s)[:, None] * (np.arange(per) / per)).ravel(), s[-1]]
    vlim = np.tile([-VMAX, VMAX], (d, 1))
    alim = np.tile([-AMAX, AMAX], (d, 1))
    instance = toppra.algorithm.TOPPRA(
        [toppra.constraint.JointVelocityConstraint(vlim),
         toppra.constraint.JointAccelerationConstraint(alim)],
        toppra.SplineInterpolator(s, points),
        gridpoints=grid,
        parametrizer="ParametrizeConstAccel",
    )
    trajectory = instance.compute_trajectory()
    if trajectory is None:
        raise RuntimeError(f"direct toppra failed: {instance.problem_data.return_code}")
    return trajectory


def _sample_direct(trajectory):
    times = np.arange(0.0, trajectory.duration, DT)
    return times, trajectory(times), trajectory(times, 1), trajectory(times, 2)


def _dense_peak_ours(retime, points, duration: float) -> float:
    """max |a| / amax of laptraj's toppra motion sampled at DENSE points (untimed)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        dense = retime(points, method="toppra", vmax=VMAX, amax=AMAX, dt=duration / DENSE)
    return float(np.max(np.abs(dense.accelerations))) / AMAX


def _dense_peak_direct(trajectory) -> float:
    """max |a| / amax of the direct toppra trajectory sampled at DENSE points."""
    times = np.linspace(0.0, trajectory.duration, DENSE + 1)
    return float(np.max(np.abs(trajectory(times, 2)))) / AMAX


def _count_solves(fn) -> int | None:
    """How many times ``fn()`` runs toppra's ``compute_trajectory`` (untimed call)."""
    import toppra.algorithm

    cls = toppra.algorithm.TOPPRA
    original = cls.compute_trajectory
    calls = []

    def spy(self, *args, **kwargs):
        calls.append(1)
        return original(self, *args, **kwargs)

    cls.compute_trajectory = spy
    try:
        fn()
    finally:
        cls.compute_trajectory = original
    return len(calls)


def run(sizes: Sequence[int] = FULL_SIZES, *,
        quintic_only_sizes: Sequence[int] = QUINTIC_ONLY_SIZES, budget: float = 2.0,
        min_repeats: int = 3) -> Section:
    """Run the section (see the module docstring)."""
    import toppra  # noqa: F401 - imported once here, outside every timing

    from laptraj.retime import retime  # ImportError: section not available

    started = time.perf_counter()
    section = Section(NAME, TITLE, columns=COLUMNS)
    repair_warnings = 0
    for n in sorted({*sizes, *quintic_only_sizes}):
        points = path(n)
        methods = ("quintic", "toppra") if n in sizes else ("quintic",)
        for method in methods:
            options = ({"duration": DURATION} if method == "quintic"
                       else {"vmax": VMAX, "amax": AMAX})

            def ours(method=method, options=options, points=points):
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always")
                    result = retime(points, method=method, dt=DT, **options)
                return result, caught

            result, caught = ours()
            repair_warnings += len(caught)
            timing = time_call(lambda f=ours: f(), budget=budget, min_repeats=min_repeats,
                               warmup=False)
            row = {
                "n": n,
                "method": f"laptraj {method}",
                "time": timing.as_dict(),
                "rows": len(result.t),
                "duration": result.duration,
                "toppra_solves": _count_solves(ours) if method == "toppra" else None,
                "peak_accel": _dense_peak_ours(retime, points, result.duration)
                if method == "toppra" else None,
                "overhead": None,
                "warnings": [str(w.message) for w in caught],
            }
            section.rows.append(row)
            if method != "toppra":
                continue
            trajectory = direct_toppra(points)
            direct = time_call(lambda p=points: direct_toppra(p), budget=budget,
                               min_repeats=min_repeats, warmup=False)
            sampled = _sample_direct(trajectory)
            sample_time = time_call(lambda t=trajectory: _sample_direct(t), budget=budget / 2,
                                    min_repeats=min_repeats)
            row["overhead"] = ratio(timing.median - direct.median, direct.median)
            section.rows.append({
                "n": n,
                "method": "direct toppra solve",
                "time": direct.as_dict(),
                "rows": None,
                "duration": float(trajectory.duration),
                "toppra_solves": 1,
                "peak_accel": _dense_peak_direct(trajectory),
                "overhead": None,
            })
            section.rows.append({
                "n": n,
                "method": "direct toppra sampling",
                "time": sample_time.as_dict(),
                "rows": len(sampled[0]),
                "duration": None,
                "toppra_solves": 0,
                "peak_accel": None,
                "overhead": None,
            })
    _targets(section)
    section.notes += [
        f"Path: LASA demo resampled to n, scaled by {SCALE:g}; quintic over {DURATION:g} s; "
        f"toppra vmax {VMAX:g}, amax {AMAX:g} per axis; output every {DT:g} s.",
        "direct toppra solve = SplineInterpolator over arc length + the same constraints and "
        "starting gridpoints + ParametrizeConstAccel + compute_trajectory(); direct toppra "
        "sampling = evaluating that trajectory every dt (positions, velocities, accelerations).",
        "overhead vs direct = (t_laptraj - t_direct_solve) / t_direct_solve; laptraj's time "
        "includes its limit checks, any re-solves (toppra solves column) and sampling.",
        f"max|a|/amax dense: the largest acceleration over {DENSE} evenly spaced times "
        "(laptraj: the same call with a small dt; direct: toppra's own evaluation).",
        f"limit-repair warnings raised by laptraj during the untimed calls: {repair_warnings}",
    ]
    section.seconds = time.perf_counter() - started
    return section


def _find(section, n, method):
    for row in section.rows:
        if row["n"] == n and row["method"] == method:
            return row
    return None


def _targets(section: Section) -> None:
    row = _find(section, 1_000, "laptraj toppra")
    section.targets.append(check("toppra n=1000 overhead over a direct toppra call",
                                 row and row["overhead"], 0.10, kind="pct"))
    row = _find(section, 100_000, "laptraj quintic")
    section.targets.append(check("quintic n=1e5 time", row and row["time"]["median"], 0.5,
                                 kind="time"))
