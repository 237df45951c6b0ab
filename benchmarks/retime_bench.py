"""The ``retime`` section: quintic and toppra time parameterization.

Path at every n: a LASA demonstration (the ``arap`` section's demo) resampled
to n samples by a cubic spline over the sample index and scaled by
``SCALE`` (a span of about 0.4). Settings: quintic over ``DURATION`` s;
toppra with ``vmax = VMAX`` and ``amax = AMAX`` on every axis; output every
``DT`` s.

Beside ``laptraj.retime(..., method="toppra")``, the same toppra problem
built directly in the benchmark: ``SplineInterpolator`` over the cumulative
arc length of the samples, the same per-axis velocity and acceleration
constraints, ``ParametrizeConstAccel``, and ``compute_trajectory()``, on
two grids: the same gridpoints laptraj solves on (every sample, each
interval split in at least two, more where the spline's third derivative
is large), and an even split (every sample, each interval split in two, at
least 1000 points: laptraj's grid before 2026-12-15); then, as another
figure, the first trajectory sampled every ``DT`` s (positions, velocities,
accelerations) through toppra's own evaluation. "Overhead" is laptraj's
time minus the same-grid direct call's, relative to it. laptraj also checks
the sampled output against the limits and re-solves (finer grid, or a
uniform time stretch) when it exceeds them by more than 1%: the table shows
how many toppra solves it made and how far each output exceeds the limits.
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
    Column.shared("n"),
    Column.shared("method"),
    Column.shared("time"),
    Column("rows", "out rows", "int"),
    Column("duration", "duration s (LASA: ratio)", "float"),
    Column("toppra_solves", "toppra solves", "int"),
    Column("peak_vel", "max|v|/vmax dense", "ratio4"),
    Column("peak_accel", "max|a|/amax dense", "ratio4"),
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


def even_grid(points: np.ndarray) -> np.ndarray:
    """Every sample's arc length, each interval split in two (at least 1000 points)."""
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))]
    per = max(2, -(-999 // (len(s) - 1)))
    return np.r_[(s[:-1, None] + np.diff(s)[:, None] * (np.arange(per) / per)).ravel(), s[-1]]


def laptraj_grid(points: np.ndarray) -> np.ndarray:
    """The gridpoints of laptraj's first toppra solve, in arc length (untimed)."""
    from laptraj.retime import toppra_

    vmax, amax = np.full(points.shape[1], VMAX), np.full(points.shape[1], AMAX)
    lengths = toppra_.arc_lengths(points)
    problem = toppra_._Problem.scaled(points, lengths, vmax, amax)
    stages = toppra_.stages_per_interval(problem.spline.cspl, problem.vlim, problem.alim)
    return toppra_.gridpoints(problem.path_params, stages) * problem.length


def direct_toppra(points: np.ndarray, grid: np.ndarray):
    """The same toppra problem on ``grid``, built and solved directly; toppra's trajectory."""
    import toppra
    import toppra.algorithm
    import toppra.constraint

    d = points.shape[1]
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))]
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


def _dense_peaks_ours(retime, points, duration: float) -> tuple[float, float]:
    """max |v| / vmax and max |a| / amax of laptraj's toppra output at DENSE points (untimed)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        dense = retime(points, method="toppra", vmax=VMAX, amax=AMAX, dt=duration / DENSE)
    return (float(np.max(np.abs(dense.velocities))) / VMAX,
            float(np.max(np.abs(dense.accelerations))) / AMAX)


def _dense_peaks_direct(trajectory) -> tuple[float, float]:
    """max |v| / vmax and max |a| / amax of a direct toppra trajectory at DENSE points."""
    times = np.linspace(0.0, trajectory.duration, DENSE + 1)
    return (float(np.max(np.abs(trajectory(times, 1)))) / VMAX,
            float(np.max(np.abs(trajectory(times, 2)))) / AMAX)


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
        min_repeats: int = 3, lasa_shapes: Sequence[str] | None = None) -> Section:
    """Run the section (see the module docstring)."""
    import toppra  # noqa: F401 - imported once here, outside every timing

    from laptraj.retime import retime  # ImportError: section not available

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
                "peak_vel": None,
                "peak_accel": None,
                "overhead": None,
                "warnings": [str(w.message) for w in caught],
            }
            section.rows.append(row)
            if method == "toppra":
                row["peak_vel"], row["peak_accel"] = _dense_peaks_ours(retime, points,
                                                                       result.duration)
                section.rows += _direct_rows(n, points, row, timing, budget, min_repeats)
    demo_rows, demo_warnings = _lasa_demo_rows(retime, lasa_shapes)
    section.rows += demo_rows
    section.rows += boundary_rows(lasa_shapes)
    repair_warnings += demo_warnings
    _targets(section)
    section.notes += [
        f"Path: LASA demo resampled to n, scaled by {SCALE:g}; quintic over {DURATION:g} s; "
        f"toppra vmax {VMAX:g}, amax {AMAX:g} per axis; output every {DT:g} s.",
        "direct toppra solve = SplineInterpolator over arc length + the same constraints + "
        "ParametrizeConstAccel + compute_trajectory(), on laptraj's gridpoints (same grid) or "
        "on every sample with each interval split in two (even grid, laptraj's grid before "
        "2026-12-15); direct toppra sampling = evaluating the same-grid trajectory every dt "
        "(positions, velocities, accelerations).",
        "overhead vs direct = (t_laptraj - t_direct_same_grid) / t_direct_same_grid; laptraj's "
        "time includes its limit checks, any re-solves (toppra solves column) and sampling.",
        f"max|v|/vmax, max|a|/amax dense: the largest over {DENSE} evenly spaced times "
        "(laptraj: the same call with a small dt; direct: toppra's own evaluation).",
        "LASA demos rows: every shape's demo 0 as recorded (1000 samples) scaled by "
        f"{SCALE:g}; worst case over the demos of each column (duration: the largest ratio "
        "of laptraj's duration to the even-grid direct call's), time = the sum.",
        "boundary rows: every shape's demo 0 with its time column, quintic under the same "
        f"limits, output every {DT / 20:g} s; worst case over the demos (duration: the largest "
        "ratio to the recorded boundary's duration; time = the sum); the last row: the median "
        "ratio of the duration of a quintic at rest at the recorded knot times (its end spike "
        "fitted to amax) to --boundary rest's.",
        f"limit-repair warnings raised by laptraj during the untimed calls: {repair_warnings}",
    ]
    return section


def _direct_rows(n, points, row, timing, budget, min_repeats) -> list[dict]:
    """The direct toppra calls beside laptraj's toppra row (whose overhead it fills)."""
    grids = {"same grid": laptraj_grid(points), "even grid": even_grid(points)}
    rows = []
    for label, grid in grids.items():
        trajectory = direct_toppra(points, grid)
        direct = time_call(lambda p=points, g=grid: direct_toppra(p, g), budget=budget,
                           min_repeats=min_repeats, warmup=False)
        if label == "same grid":
            row["overhead"] = ratio(timing.median - direct.median, direct.median)
            same = trajectory
        peak_vel, peak_accel = _dense_peaks_direct(trajectory)
        rows.append({
            "n": n, "method": f"direct toppra solve, {label} ({len(grid)} points)",
            "time": direct.as_dict(), "rows": None, "duration": float(trajectory.duration),
            "toppra_solves": 1, "peak_vel": peak_vel, "peak_accel": peak_accel,
            "overhead": None,
        })
    sampled = _sample_direct(same)
    sample_time = time_call(lambda t=same: _sample_direct(t), budget=budget / 2,
                            min_repeats=min_repeats)
    rows.append({
        "n": n, "method": "direct toppra sampling", "time": sample_time.as_dict(),
        "rows": len(sampled[0]), "duration": None, "toppra_solves": 0, "peak_vel": None,
        "peak_accel": None, "overhead": None,
    })
    return rows


def _lasa_demo_rows(retime, shapes: Sequence[str] | None) -> tuple[list[dict], int]:
    """laptraj toppra against the even-grid direct call on LASA demos (worst cases)."""
    from tests.lasa import lasa_demo, lasa_folder

    if shapes is None:
        shapes = sorted(p.stem for p in lasa_folder().glob("*.mat"))
    ours = {"time": 0.0, "solves": 0, "v": 0.0, "a": 0.0, "duration": 0.0}
    theirs = {"time": 0.0, "v": 0.0, "a": 0.0}
    warned = 0
    for shape in shapes:
        points = SCALE * lasa_demo(shape, 0)[0]
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            tic = time.perf_counter()
            result = retime(points, method="toppra", vmax=VMAX, amax=AMAX, dt=DT)
            ours["time"] += time.perf_counter() - tic
        warned += len(caught)
        ours["solves"] += _count_solves(
            lambda p=points: retime(p, method="toppra", vmax=VMAX, amax=AMAX, dt=DT))
        tic = time.perf_counter()
        trajectory = direct_toppra(points, even_grid(points))
        theirs["time"] += time.perf_counter() - tic
        for store, peaks in ((ours, _dense_peaks_ours(retime, points, result.duration)),
                             (theirs, _dense_peaks_direct(trajectory))):
            store["v"], store["a"] = max(store["v"], peaks[0]), max(store["a"], peaks[1])
        ours["duration"] = max(ours["duration"], result.duration / float(trajectory.duration))
    label = f"LASA demos ({len(shapes)} shapes)"
    rows = [
        {"n": 1000, "method": f"{label}: laptraj toppra",
         "time": {"median": ours["time"], "min": ours["time"], "max": ours["time"], "repeats": 1},
         "rows": None, "duration": ours["duration"], "toppra_solves": ours["solves"],
         "peak_vel": ours["v"], "peak_accel": ours["a"], "overhead": None},
        {"n": 1000, "method": f"{label}: direct toppra, even grid",
         "time": {"median": theirs["time"], "min": theirs["time"], "max": theirs["time"],
                  "repeats": 1},
         "rows": None, "duration": 1.0, "toppra_solves": len(shapes),
         "peak_vel": theirs["v"], "peak_accel": theirs["a"], "overhead": None},
    ]
    return rows, warned


def _find(section, n, method):
    for row in section.rows:
        if row["n"] == n and row["method"] == method:
            return row
    return None


def _targets(section: Section) -> None:
    row = _find(section, 1_000, "laptraj toppra")
    section.targets.append(check("toppra n=1000 overhead over a same-grid direct toppra call",
                                 row and row["overhead"], 0.15, kind="pct"))
    section.targets.append(check("toppra n=1000 max|v|/vmax on the sampled output",
                                 row and row["peak_vel"], 1.01, kind="ratio4"))
    section.targets.append(check("toppra n=1000 max|a|/amax on the sampled output",
                                 row and row["peak_accel"], 1.01, kind="ratio4"))
    for row in section.rows:
        if row["method"].endswith("laptraj toppra") and row["method"].startswith("LASA"):
            section.targets.append(check("toppra LASA demos: worst max|v|/vmax",
                                         row["peak_vel"], 1.01, kind="ratio4"))
            section.targets.append(check("toppra LASA demos: worst max|a|/amax",
                                         row["peak_accel"], 1.01, kind="ratio4"))
            section.targets.append(check("toppra LASA demos: worst duration / even-grid direct",
                                         row["duration"], 1.02, kind="ratio4"))
        if row["method"].endswith("--boundary rest"):
            section.targets.append(check("quintic --boundary rest, LASA: worst max|a|/amax",
                                         row["peak_accel"], 1.01, kind="ratio4"))
        if row["method"].endswith("--boundary recorded"):
            section.targets.append(check("quintic --boundary recorded, LASA: worst max|a|/amax",
                                         row["peak_accel"], 1.01, kind="ratio4"))
    row = _find(section, 100_000, "laptraj quintic")
    section.targets.append(check("quintic n=1e5 time", row and row["time"]["median"], 0.5,
                                 kind="time"))


def _old_rest_duration(points, times) -> float:
    """Duration of a quintic at rest at the recorded knot times, fitted to the limits
    (laptraj's ``rest`` before 2026-12-15)."""
    from laptraj.retime import limits
    from laptraj.retime.quintic import quintic_spline

    spline = quintic_spline(times, points)
    motion = limits.Motion(
        evaluate=lambda at, orders: tuple(spline(at, order) for order in orders),
        nominal_breaks=times, nominal_knots=times, smooth_breaks=True,
    )
    lim = np.full(points.shape[1], VMAX), np.full(points.shape[1], AMAX)
    return limits.fit_to_limits(motion, *lim).duration


def boundary_rows(shapes: Sequence[str] | None = None) -> list[dict]:
    """quintic rest and recorded on LASA demos with their time columns (worst cases)."""
    from laptraj.retime import retime
    from tests.lasa import lasa_demo, lasa_folder

    if shapes is None:
        shapes = sorted(p.stem for p in lasa_folder().glob("*.mat"))
    worst = {"rest": [0.0, 0.0, 0.0, 0.0], "recorded": [0.0, 0.0, 0.0, 0.0]}
    old = []
    for shape in shapes:
        points, times = lasa_demo(shape, 0)
        points = SCALE * points
        recorded_duration = None
        for boundary in ("recorded", "rest"):
            tic = time.perf_counter()
            timed = retime(points, times, vmax=VMAX, amax=AMAX, dt=DT / 20, boundary=boundary)
            seconds = time.perf_counter() - tic
            peak_v = float(np.abs(timed.velocities).max()) / VMAX
            peak_a = float(np.abs(timed.accelerations).max()) / AMAX
            if boundary == "recorded":
                recorded_duration = timed.duration
            ratio_to_recorded = timed.duration / recorded_duration
            store = worst[boundary]
            store[0] += seconds
            store[1] = max(store[1], peak_v)
            store[2] = max(store[2], peak_a)
            store[3] = max(store[3], ratio_to_recorded)
        old.append(_old_rest_duration(points, times) / timed.duration)
    rows = []
    for boundary, (seconds, peak_v, peak_a, ratio_to_recorded) in worst.items():
        rows.append({
            "n": 1000, "method": f"LASA demos ({len(shapes)} shapes, time column): quintic "
                                 f"--boundary {boundary}",
            "time": {"median": seconds, "min": seconds, "max": seconds, "repeats": 1},
            "rows": None, "duration": ratio_to_recorded, "toppra_solves": None,
            "peak_vel": peak_v, "peak_accel": peak_a, "overhead": None,
        })
    rows.append({
        "n": 1000, "method": "  same, at rest at the recorded knot times (before 2026-12-15)",
        "time": None, "rows": None, "duration": float(np.median(old)), "toppra_solves": None,
        "peak_vel": None, "peak_accel": None, "overhead": None,
    })
    return rows
