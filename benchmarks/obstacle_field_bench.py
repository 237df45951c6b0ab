"""Rows of the ``constraints`` section: edits through fields of many discs.

The edit of the section (LASA ``Angle`` demo 0, 1000 samples, the start
held, the goal moved by (1, 2) within a tolerance of 0.5), through ``K``
discs placed uniformly at random (``default_rng(K)``) over the scene (the
edit's bounding box grown by 2), covering 5 % of it, none within 0.05 of
a known clear path: the convex optimum without obstacles bent aside by up
to 0.8 (``0.8 sin(pi s)`` along its normal, so the start and the goal stay)
nor of the start and the goal's tolerance ball. The convex optimum runs
through some of the discs, so the obstacle loop (from a clear path found by
the homotopy on the discs' sizes, routed through free cells where that is
pinched) has to move it around them. Built as
arrays (``K`` obstacles would take a YAML file of ``K`` lines to read).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

COVER = 0.05
GAP = 0.05


def field_problem(K: int, cover: float = COVER):
    """``(trajectory, system, radius, discs the convex optimum crosses)``."""
    from benchmarks.constraints_bench import _constraints, _demo, _problem
    from laptraj.constraints.system import Obstacle
    from laptraj.pipeline import build_pipeline, run_pipeline

    points = _demo()
    traj, system = _problem(points, _constraints(points, obstacles=False))
    x0 = run_pipeline(build_pipeline(stages=["align", "laplace"]), traj, system).points
    tangent = np.gradient(x0, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1)[:, None]
    normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    clear = x0 + (0.8 * np.sin(np.pi * np.linspace(0, 1, len(x0))))[:, None] * normal
    lo = np.minimum(x0.min(0), clear.min(0)) - 2.0
    hi = np.maximum(x0.max(0), clear.max(0)) + 2.0
    radius = float(np.sqrt(cover * np.prod(hi - lo) / (K * np.pi)))
    rng = np.random.default_rng(K)
    ball = system.balls[0]
    kept: list[np.ndarray] = []
    while sum(len(c) for c in kept) < K:
        c = lo + rng.random((K, 2)) * (hi - lo)
        far = (_gap(clear, c, radius) > GAP) & (np.linalg.norm(c - x0[0], axis=1) > radius + GAP)
        far &= np.linalg.norm(c - ball.center, axis=1) > radius + ball.radius + GAP
        kept.append(c[far])
    centres = np.concatenate(kept)[:K]
    obstacles = tuple(Obstacle("sphere", f"field: obstacles[{j}]", center=c, radius=radius)
                      for j, c in enumerate(centres))
    system = dataclasses.replace(system, obstacles=obstacles, kinds=None)
    crossed = int(np.sum(_gap(x0, centres, radius) < 0))
    return traj, system, radius, crossed


def _gap(path, centres, radius):
    """Each disc's smallest distance from the path (its segments)."""
    from laptraj.constraints.system import Obstacle
    from laptraj.solvers.obstacle_field import Field

    field = Field([Obstacle("sphere", "", center=c, radius=radius) for c in centres])
    p0, p1 = path[:-1], path[1:]
    seg, ob, _ = field.pairs(np.minimum(p0, p1), np.maximum(p0, p1), np.full(field.k, GAP))
    out = np.full(len(centres), np.inf)
    np.minimum.at(out, ob, field.exact(p0[seg], p1[seg], ob)[0])
    return out


def field_row(section, K: int, budget: float) -> dict:
    """One timed row: align,laplace through ``K`` discs (CPU time in the note); an edit
    that finds no clear path is one timed attempt, its error in the note."""
    from benchmarks.common import Timing, time_call
    from benchmarks.constraints_bench import _seconds, _solvers
    from laptraj.errors import LaptrajError
    from laptraj.pipeline import build_pipeline, run_pipeline
    from laptraj.solvers.obstacles import closest

    traj, system, radius, crossed = field_problem(K)
    pipeline = build_pipeline(stages=["align", "laplace"])
    cpu: list[float] = []

    def once():
        began = time.process_time()
        try:
            return run_pipeline(pipeline, traj, system)
        finally:
            cpu.append(time.process_time() - began)

    row = {"case": f"{K} discs (r = {radius:.3g}, {100 * COVER:g} % cover) around a clear path",
           "n": len(traj.points), "ok": False}
    began = time.perf_counter()
    try:
        state = once()
    except LaptrajError as exc:
        row.update(time=Timing.of([time.perf_counter() - began]).as_dict(),
                   note=f"no clear path found: {str(exc)[:160]}; the convex optimum crosses "
                        f"{crossed} discs; CPU time {_seconds(cpu[-1] if cpu else 0.0)}")
        section.rows.append(row)
        return row
    figures = state.reports[-1].figures
    timing = time_call(once, budget=budget, min_repeats=2, cap=12.0, warmup=False)
    row.update(time=timing.as_dict(), ok=bool(figures.get("scp_converged")),
               scp_iterations=figures.get("scp_iterations"),
               qp_iterations=figures.get("qp_iterations"),
               clearance=float(closest(state.points, system.obstacles)[1].min()),
               note=("converged" if figures.get("scp_converged") else "iteration limit")
               + f"; the convex optimum crosses {crossed} discs"
               + f"; QP solves {_solvers(figures.get('qp_solvers'))}"
               + f"; CPU time median {_seconds(float(np.median(cpu)))}")
    section.rows.append(row)
    return row


def check_row(section, K: int, budget: float) -> dict:
    """The final check (every constraint of the edit, ``K`` discs) of the recorded path."""
    from benchmarks.common import time_call
    from benchmarks.constraints_bench import _seconds
    from laptraj.constraints.check import worst

    traj, system, radius, _ = field_problem(K)
    cpu: list[float] = []

    def once():
        began = time.process_time()
        worst(system, traj.points)
        cpu.append(time.process_time() - began)

    timing = time_call(once, budget=budget, min_repeats=3)
    row = {"case": f"final check of {K} discs (every sample and segment)",
           "n": len(traj.points), "time": timing.as_dict(),
           "clearance": float(worst(system, traj.points)["obstacle"].amount) * -1.0,
           "note": f"CPU time median {_seconds(float(np.median(cpu)))}; the grid prefilter, "
                   "exact distances of the pairs near the path"}
    section.rows.append(row)
    return row
