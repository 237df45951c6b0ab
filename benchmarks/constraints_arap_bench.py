"""The ``constraints-arap`` section: the default pipeline under obstacles and tolerances.

The edits of the ``constraints`` section (:mod:`benchmarks.constraints_bench`:
LASA ``Angle`` demo 0, the goal moved within a tolerance ball, a disc and a
box across the recorded path, clearance 0.1; the demo resampled to n = 1e4;
a 3-D lift with three spheres) through ``align,laplace,arap``, in-process.
Each row gives the whole pipeline's wall and CPU time (the machine is
shared: its load moves the wall time several-fold) and the ``arap`` stage's share,
its iterations and QP solves, the eq-21 cost before and after, and the
smallest clearance of the result. One more row edits a closed loop
(``closed: true``: a wavy circle, a disc across its closing segment, a box,
a moved target and a tolerance goal; :func:`_loop`), with no target of its
own.
"""

from __future__ import annotations

import time

import numpy as np

from benchmarks.common import Column, Section, Timing, check, time_call
from benchmarks.constraints_bench import _constraints, _demo, _problem

NAME = "constraints-arap"
TITLE = "constraints: tolerance ball + obstacles across a LASA demo (align,laplace,arap)"

COLUMNS = [
    Column("case", "case"),
    Column("n", "n", "int"),
    Column("time", "pipeline time median [min, max] xreps", "timing"),
    Column("cpu", "pipeline CPU time (one run)", "time"),
    Column("arap_time", "arap stage (last run)", "time"),
    Column("iterations", "arap iterations", "int"),
    Column("qp_solves", "QP solves", "int"),
    Column("cost_start", "eq-21 cost after laplace", "sci"),
    Column("cost_end", "eq-21 cost after arap", "sci"),
    Column("clearance", "smallest clearance", "float"),
    Column("note", "note"),
]


def _loop(n: int = 1000):
    """A closed wavy circle (radius 10 +- 1, five waves) of n samples and its constraints
    YAML: a disc (radius 2) across the closing segment, a 2 x 2 box across the loop a
    third of the way round, sample n/8 moved by (1, 0.5), sample n/2 to within 0.4 of a
    point off the loop, clearance 0.1."""
    t = np.linspace(0, 2 * np.pi, n, endpoint=False) + 2 * np.pi / n
    r = 10 + np.sin(5 * t)
    points = np.column_stack([r * np.cos(t), r * np.sin(t)])
    w, q, f = 0.5 * (points[-2] + points[-1]), points[n // 3], points[n // 8]
    text = (f"constraints:\n- {{index: {n // 8}, position: {(f + [1.0, 0.5]).tolist()!r}}}\n"
            f"- {{index: {n // 2}, position: [-10.5, 1.0], tolerance: 0.4}}\n"
            f"obstacles:\n- sphere: {{center: {w.tolist()!r}, radius: 2.0}}\n"
            f"- box: {{min: {(q - 1).tolist()!r}, max: {(q + 1).tolist()!r}}}\n"
            "clearance: 0.1\nclosed: true\n")
    return points, text


def _row(section: Section, case: str, points, budget: float, text: str | None = None) -> dict:
    from laptraj.pipeline import build_pipeline, run_pipeline
    from laptraj.solvers.obstacles import clearances

    traj, system = _problem(points, _constraints(points) if text is None else text)
    pipeline = build_pipeline(stages=["align", "laplace", "arap"])
    small = len(points) <= 1000
    if small:  # a warm-up run (imports); the large edit takes minutes: its one run counts
        run_pipeline(pipeline, traj, system)
    began, wall = time.process_time(), time.perf_counter()
    state = run_pipeline(pipeline, traj, system)
    cpu, wall = time.process_time() - began, time.perf_counter() - wall
    if small:
        timing = time_call(lambda: run_pipeline(pipeline, traj, system), budget=budget,
                           min_repeats=3, warmup=False, cap=60.0)
    else:
        timing = Timing.of([wall])
    report = state.reports[-1]  # arap
    figures = report.figures
    row = {"case": case, "n": len(points), "time": timing.as_dict(),
           "cpu": cpu, "arap_time": report.seconds, "iterations": figures["iterations"],
           "qp_solves": figures.get("qp_solves"), "cost_start": figures["cost_start"],
           "cost_end": figures["cost_end"],
           "clearance": float(clearances(state.points, system.obstacles,
                                         system.closed).min()),
           "note": ("converged" if figures["converged"] else "iteration limit")
           + ("" if figures.get("constraints_active") else ", constraints inactive")}
    section.rows.append(row)
    return row


def run(*, budget: float = 2.0, big: int = 10_000) -> Section:
    """Run the section."""
    started = time.perf_counter()
    section = Section(NAME, TITLE, columns=COLUMNS)
    r1000 = _row(section, "LASA Angle, disc + box + tolerance (2-D)", _demo(), budget)
    rbig = _row(section, "the same, resampled", _demo(big), budget)
    r3d = _row(section, "3-D lift, 3 spheres + tolerance", _demo(1000, 3), budget)
    loop, text = _loop()
    _row(section, "closed wavy loop, disc across the closing segment + box + tolerance", loop,
         budget, text)
    section.targets += [
        check("n = 1000, 2-D, align,laplace,arap", r1000["time"]["median"], 0.05, kind="time"),
        check(f"n = {big}, 2-D, align,laplace,arap", rbig["time"]["median"], 1.0, kind="time"),
        check("n = 1000, 3-D, 3 spheres, align,laplace,arap", r3d["time"]["median"], 0.1,
              kind="time"),
    ]
    section.seconds = time.perf_counter() - started
    return section
