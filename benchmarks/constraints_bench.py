"""The ``constraints`` section: tolerance balls, regions and obstacles.

Input: LASA ``Angle`` demo 0 (1000 samples, 2-D). The edit: the start held,
the goal moved by (1, 2) within a tolerance of 0.5, a disc (radius 2) and a
box (2 x 2) centred on recorded samples 300 and 650, so the recorded path
runs through both, clearance 0.1.

* in-process, ``align,laplace`` (the default pipeline with ``arap``: the
  ``constraints-arap`` section): n = 1000; n = 1e4 (the demo resampled); a 3-D lift (z = 4 sin) with
  three spheres across the path;
* large n (the demo resampled to 1e5 and 1e6 samples, the same edit): one timed
  run each (wall and CPU time, peak memory) in a child process, a size skipped
  when the trend of the smaller ones says it would not fit the section's time
  budget and stopped when it has used what is left of it (or 10 GiB of address
  space); the time exponent from n = 1e4 to the largest size run;
* many obstacles (:mod:`benchmarks.obstacle_field_bench`): the n = 1000 edit through
  fields of 1000 and 10000 random discs around a known clear path, and the final
  check of 20000 discs;
* whole process: ``laptraj edit`` with the obstacles and the tolerance
  against the same command with the exact goal and no obstacles (the
  equality-only path, which does not import the convex solver);
* peer: the convex problem of one obstacle linearisation (the tolerance
  ball, a region and the half-spaces of both obstacles at the convex
  optimum) written in cvxpy the way the ELTE code writes its problems
  (dense Laplacian, ``cp.sum_squares``, the objective normalised by a
  constant so that the solver's tolerances apply), solved by cvxpy's
  Clarabel with its default tolerances, against laptraj's sparse, scaled
  formulation: objective agreement and speed.
"""

from __future__ import annotations

import dataclasses
import io
import math
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from benchmarks.common import (
    Column,
    Section,
    Target,
    Timing,
    check,
    check_flag,
    format_time,
    ratio,
    size_label,
    time_call,
)

NAME = "constraints"
TITLE = "constraints: tolerance ball + obstacles across a LASA demo (align,laplace)"
SHAPE, DEMO = "Angle", 0

COLUMNS = [
    Column.shared("case"),
    Column.shared("n"),
    Column.shared("time"),
    Column("scp_iterations", "SCP iterations", "int"),
    Column("qp_iterations", "IPM iterations", "int"),
    Column("clearance", "smallest clearance", "float"),
    Column.shared("note"),
]


def _demo(n: int = 1000, d: int = 2) -> np.ndarray:
    from tests.lasa import lasa_demo

    points, _ = lasa_demo(SHAPE, DEMO)
    if n != len(points):
        s = np.linspace(0, len(points) - 1, n)
        points = np.column_stack([np.interp(s, np.arange(len(points)), points[:, j])
                                  for j in range(points.shape[1])])
    if d == 3:
        z = 4.0 * np.sin(np.linspace(0, np.pi, n))
        points = np.column_stack([points, z])
    return points


def _constraints(points: np.ndarray, obstacles: bool = True, tolerance: bool = True) -> str:
    n, d = points.shape
    goal = points[-1].copy()
    goal[:2] += [1.0, 2.0]
    lines = ["constraints:",
             f"  - {{index: 0, position: {points[0].tolist()!r}}}",
             f"  - {{index: -1, position: {goal.tolist()!r}"
             + (", tolerance: 0.5}" if tolerance else "}")]
    if not obstacles:
        return "\n".join(lines) + "\n"
    lines.append("obstacles:")
    if d == 2:
        c1, c2 = points[3 * n // 10], points[65 * n // 100]
        lines.append(f"  - sphere: {{center: {c1.tolist()!r}, radius: 2.0}}")
        lines.append(f"  - box: {{min: {(c2 - 1).tolist()!r}, max: {(c2 + 1).tolist()!r}}}")
    else:
        for k in (25, 50, 75):
            lines.append(f"  - sphere: {{center: {points[k * n // 100].tolist()!r}, radius: 2.0}}")
    lines.append("clearance: 0.1")
    return "\n".join(lines) + "\n"


def _problem(points: np.ndarray, text: str):
    from laptraj import Trajectory, read_constraints, resolve

    traj = Trajectory(tuple("xyz"[: points.shape[1]]), points, None)
    return traj, resolve(read_constraints(io.StringIO(text), "bench.yaml"), traj)


def _in_process(section: Section, case: str, points: np.ndarray, budget: float) -> dict:
    from laptraj.pipeline import build_pipeline, run_pipeline
    from laptraj.solvers.obstacles import clearances

    traj, system = _problem(points, _constraints(points))
    pipeline = build_pipeline(stages=["align", "laplace"])
    state = run_pipeline(pipeline, traj, system)
    figures = state.reports[-1].figures
    cpu: list[float] = []

    def once():
        began = time.process_time()
        run_pipeline(pipeline, traj, system)
        cpu.append(time.process_time() - began)

    timing = time_call(once, budget=budget, min_repeats=3, cap=30.0)
    row = {"case": case, "n": len(points), "time": timing.as_dict(),
           "scp_iterations": figures.get("scp_iterations"),
           "qp_iterations": figures.get("qp_iterations"),
           "clearance": float(clearances(state.points, system.obstacles).min()),
           "note": ("converged" if figures.get("scp_converged") else "iteration limit")
           + f"; QP solves {_solvers(figures.get('qp_solvers'))}"
           + f"; CPU time median {_seconds(float(np.median(cpu)))} (this process, all threads)"}
    section.rows.append(row)
    return row


#: Address-space limit of a large-n run's child process (bytes).
LARGE_MEMORY_LIMIT = 10 * 2**30


def _large_child(n: int) -> None:
    """One large-n edit in this (child) process; its figures as one JSON line on stdout."""
    import json
    import resource

    from laptraj.pipeline import build_pipeline, run_pipeline
    from laptraj.solvers.obstacles import clearances

    pipeline = build_pipeline(stages=["align", "laplace"])
    points = _demo(n)
    traj, system = _problem(points, _constraints(points))
    # when the edit starts (the clock's time): a stopped run's parent knows how long
    # the edit itself ran
    print(json.dumps({"started": time.time()}), flush=True)
    began, cpu = time.perf_counter(), time.process_time()
    state = run_pipeline(pipeline, traj, system)
    wall, cpu = time.perf_counter() - began, time.process_time() - cpu
    figures = state.reports[-1].figures
    print(json.dumps({
        "wall": wall, "cpu": cpu,
        "scp_iterations": figures.get("scp_iterations"),
        "qp_iterations": figures.get("qp_iterations"),
        "converged": bool(figures.get("scp_converged")),
        "qp_solvers": _solvers(figures.get("qp_solvers")),
        "clearance": float(clearances(state.points, system.obstacles).min()),
        "peak_rss": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024}))


def _run_large(n: int, timeout: float) -> tuple[dict | None, str, float | None]:
    """:func:`_large_child` in a child process, stopped after ``timeout`` seconds
    or at :data:`LARGE_MEMORY_LIMIT`; (figures, "", None) or (None, why it stopped,
    the seconds the edit itself had run when stopped for time: None before it began)."""
    import json
    import resource

    def limit():  # pragma: no cover - runs in the child
        resource.setrlimit(resource.RLIMIT_AS, (LARGE_MEMORY_LIMIT, LARGE_MEMORY_LIMIT))

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    code = f"from benchmarks.constraints_bench import _large_child; _large_child({n})"
    try:
        done = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True,
                              text=True, timeout=timeout, preexec_fn=limit, check=False)
    except subprocess.TimeoutExpired as exc:
        stopped = time.time()
        out = exc.stdout or b""
        text = out.decode(errors="replace") if isinstance(out, bytes) else out
        began = [json.loads(line)["started"] for line in text.splitlines()
                 if line.startswith('{"started"')]
        ran = stopped - began[0] if began else None
        return None, f"stopped after {_seconds(timeout)} (the budget left): not finished", ran
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["no message"])[-1]
        if "MemoryError" in done.stderr:
            return None, f"stopped at the {LARGE_MEMORY_LIMIT / 2**30:.0f} GiB memory limit", None
        return None, f"failed (exit {done.returncode}): {last}", None
    return json.loads(done.stdout.strip().splitlines()[-1]), "", None


def _large(section: Section, sizes, budget: float, small: dict) -> tuple[dict, dict]:
    """One timed run per size (large n: no repeats), in increasing order, each in a
    child process (its peak memory measured, bounded in time and memory).

    A size runs when the trend of the sizes before it (their time exponent,
    at least 1) predicts it within what is left of ``budget`` seconds, and is
    stopped when it has used all that is left; otherwise its row says so and
    its figures are not measured. Returns the measured wall times and, for the
    sizes stopped, the time they had used.
    """
    measured = {small["n"]: small["time"]["median"]}
    stopped: dict[int, tuple[float, float | None, str]] = {}
    left = budget
    for n in sizes:
        (n0, t0), (n1, t1) = sorted(measured.items())[-2:] if len(measured) > 1 else (
            (1, 0.0), next(iter(measured.items())))
        slope = max(1.0, math.log(t1 / t0) / math.log(n1 / n0)) if t0 > 0 else 1.0
        predicted = t1 * (n / n1) ** slope
        if stopped or predicted > left:
            section.rows.append({"case": "the same, resampled (not run)", "n": n,
                                 "note": "a smaller size did not finish" if stopped else
                                 f"predicted {_seconds(predicted)} from the smaller "
                                 f"sizes, over the {_seconds(left)} left of the budget"})
            continue
        began = time.perf_counter()
        figures, why, ran = _run_large(n, left)
        used = time.perf_counter() - began
        left -= used
        if figures is None:
            stopped[n] = (used, ran, why)
            section.rows.append({"case": "the same, resampled (stopped)", "n": n,
                                 "note": f"predicted {_seconds(predicted)}; {why}"})
            continue
        measured[n] = figures["wall"]
        section.rows.append({
            "case": "the same, resampled (one run)", "n": n,
            "time": Timing.of([figures["wall"]]).as_dict(),
            "scp_iterations": figures["scp_iterations"],
            "qp_iterations": figures["qp_iterations"],
            "clearance": figures["clearance"],
            "note": ("converged" if figures["converged"] else "iteration limit")
            + f"; QP solves {figures['qp_solvers']}"
            + f"; CPU time {_seconds(figures['cpu'])} (all threads)"
            + f"; peak memory {figures['peak_rss'] / 2**20:.0f} MiB (child process)"})
    return measured, stopped


#: The largest size's time target (seconds, one run).
LARGE_LIMIT = 60.0


def _top_target(top: int, measured: dict, stopped: dict) -> Target:
    """The time target of the largest size: its one run's time; a run stopped for the
    budget fails it only when the edit itself had run past the limit (else not
    measured: the budget ran out first), one out of memory or failed fails it."""
    label = f"n = {size_label(top)}, 2-D (one run)"
    if top not in stopped:
        return check(label, measured.get(top), LARGE_LIMIT, kind="time")
    used, ran, why = stopped[top]
    limit = f"< {format_time(LARGE_LIMIT)}"
    if why.startswith("stopped after"):
        if ran is None:
            return Target(label, limit, f"not measured (stopped after {format_time(used)}, "
                          "before the edit began)", None)
        return Target(label, limit, f"> {format_time(ran)} (stopped: the budget left)",
                      False if ran >= LARGE_LIMIT else None)
    return Target(label, limit, why, False)


def _exponent(measured: dict, n0: int, n1: int) -> float | None:
    """The time exponent ``log(t1 / t0) / log(n1 / n0)``, None when a size was not run."""
    if n0 not in measured or n1 not in measured or n1 == n0:
        return None
    return math.log(measured[n1] / measured[n0]) / math.log(n1 / n0)


def _solvers(counts) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted((counts or {}).items())) or "none"


def _seconds(value: float) -> str:
    return f"{value * 1e3:.0f} ms" if value < 1 else f"{value:.2f} s"


def _whole_process(section: Section, repeats: int) -> float | None:
    points = _demo()
    script = os.path.join(os.path.dirname(sys.executable), "laptraj")
    laptraj = [script] if os.access(script, os.X_OK) else [sys.executable, "-m",
                                                            "laptraj_cli.main"]
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    with tempfile.TemporaryDirectory(prefix="laptraj-bench-constraints-") as work:
        path = os.path.join(work, "demo.csv")
        with open(path, "w") as f:
            f.write("x,y\n" + "".join(f"{x!r},{y!r}\n" for x, y in points.tolist()))
        files = {}
        for label, text in (("with", _constraints(points)),
                            ("without", _constraints(points, obstacles=False, tolerance=False))):
            files[label] = os.path.join(work, f"{label}.yaml")
            with open(files[label], "w") as f:
                f.write(text)
        argv = {label: [*laptraj, "edit", path, "-c", file, "--stages", "align,laplace", "-o",
                        os.path.join(work, f"{label}.csv")] for label, file in files.items()}
        samples: dict[str, list[float]] = {label: [] for label in argv}
        for rep in range(repeats + 1):
            for label, args in argv.items():
                began = time.perf_counter()
                done = subprocess.run(args, env=env, capture_output=True, text=True, check=False)
                if done.returncode != 0:
                    raise RuntimeError(f"{' '.join(args)}: {done.stderr.strip()}")
                if rep:
                    samples[label].append(time.perf_counter() - began)
    timings = {label: Timing.of(v) for label, v in samples.items()}
    for label in ("without", "with"):
        section.rows.append({"case": f"laptraj edit (process), {label} obstacles + tolerance",
                             "n": len(points), "time": timings[label].as_dict(),
                             "note": "equality-only path" if label == "without" else ""})
    return ratio(timings["with"].median, timings["without"].median)


def _peer(section: Section, budget: float) -> tuple[float | None, float | None]:
    try:
        import cvxpy as cp
    except ImportError:
        section.notes.append("peer: cvxpy is not installed (bench extra)")
        return None, None
    from laptraj.constraints.system import Box
    from laptraj.solvers import qp
    from laptraj.solvers.constrained import coefficients
    from laptraj.solvers.obstacles import linearise, segment_distances

    points = _demo()
    traj, system = _problem(points, _constraints(points))
    n, d = points.shape
    region = Box(n // 2, points[n // 2] + [0.5, 0.5], points[n // 2] + [1.5, 1.5], "region")
    a, b = coefficients(points, "uniform", False)
    problem = qp.Problem(points, a, b, np.ones(n, dtype=bool), fixed=system.indices,
                         fixed_targets=system.targets, balls=system.balls, regions=(region,))
    start, _ = qp.solve(problem)
    active = [np.flatnonzero(segment_distances(start, ob)[0] < 2.5) for ob in system.obstacles]
    halfspaces = linearise(start, system.obstacles, system.clearance, active)

    def solve():
        # a fresh problem each time: the factorisation is timed too
        return qp.solve_laplacian(dataclasses.replace(problem), halfspaces)

    ours, info = solve()
    ours_value = qp.objective(problem, ours)
    miss = max(
        float(np.max(halfspaces.offsets - np.einsum("ij,ij->i", halfspaces.normals,
                                                     halfspaces.points(ours)))),
        float(np.linalg.norm(ours[system.balls[0].index] - system.balls[0].center)
              - system.balls[0].radius),
        float(np.max(np.maximum(region.lo - ours[region.index], ours[region.index] - region.hi))))
    t_ours = time_call(solve, budget=budget, min_repeats=3)

    L = qp.laplacian_operator(a, b, np.ones(n, dtype=bool), False).toarray()
    delta = L @ points
    move = float(np.abs(system.balls[0].center - points[system.balls[0].index]).max())
    weight = n**3 / move**2

    def peer():
        X = cp.Variable((n, d))
        cons = [X[i] == t for i, t in zip(system.indices, system.targets, strict=True)]
        cons += [cp.norm(X[ball.index] - ball.center) <= ball.radius for ball in system.balls]
        cons += [X[region.index] >= region.lo, X[region.index] <= region.hi]
        h = halfspaces
        point = cp.multiply((1 - h.t)[:, None], X[h.index]) + cp.multiply(h.t[:, None],
                                                                            X[h.other])
        cons += [cp.sum(cp.multiply(h.normals, point), axis=1) >= h.offsets]
        # The objective (about 6e-7 here) is normalised by its natural size,
        # (s / n^1.5)^2 with s the goal's move (problem data only): left as
        # it is, it lies below Clarabel's absolute tolerances (1e-8), and
        # even with those tightened to 1e-14 the solver stops
        # "optimal_inaccurate" 2.8 % above the optimum, with the tolerance
        # ball not active (a Lagrangian lower bound from a dense solve
        # certifies laptraj's value to 1e-8). Default tolerances otherwise.
        prob = cp.Problem(cp.Minimize(weight * cp.sum_squares(L @ X - delta)), cons)
        prob.solve(solver="CLARABEL")
        if prob.status not in ("optimal", "optimal_inaccurate"):
            raise RuntimeError(f"cvxpy: {prob.status}")
        status.append(prob.status)
        return prob.value / weight

    # "optimal_inaccurate" (cvxpy's Clarabel stopping at its reduced
    # tolerances) is timed and compared too, its status in the row's note.
    status: list[str] = []
    peer_value = peer()
    t_peer = time_call(peer, budget=budget, min_repeats=1, cap=60.0)
    agreement = abs(peer_value - ours_value) / abs(ours_value)
    section.rows.append({"case": "one linearisation (convex QP): laptraj", "n": n,
                         "time": t_ours.as_dict(),
                         "note": f"objective {ours_value:.10g}, largest miss {miss:.1e}; "
                                 f"{info['solver']}, factorisation included"})
    section.rows.append({"case": "same problem in cvxpy (dense L, ELTE style)", "n": n,
                         "time": t_peer.as_dict(),
                         "note": f"objective {peer_value:.10g} (rel. diff {agreement:.1e}); "
                                 f"cvxpy status {status[0]}"})
    return agreement, ratio(t_peer.median, t_ours.median)


def run(*, budget: float = 2.0, big: int = 10_000, process_repeats: int = 5,
        peer: bool = True, large: tuple = (100_000, 1_000_000),
        large_budget: float = 90.0, field_sizes: tuple = (1_000, 10_000)) -> Section:
    """Run the section."""
    from benchmarks.obstacle_field_bench import check_row, field_row

    section = Section(NAME, TITLE, columns=COLUMNS)
    r1000 = _in_process(section, "LASA Angle, disc + box + tolerance (2-D)", _demo(), budget)
    rbig = _in_process(section, "the same, resampled", _demo(big), budget)
    measured, stopped = _large(section, large, large_budget, rbig) if large else ({}, {})
    r3d = _in_process(section, "3-D lift, 3 spheres + tolerance", _demo(1000, 3), budget)
    fields = {K: field_row(section, K, budget) for K in field_sizes}
    if field_sizes:
        check_row(section, max(field_sizes) * 2, budget)
    process = _whole_process(section, process_repeats)
    agreement, speedup = None, None
    if peer:
        try:
            agreement, speedup = _peer(section, budget)
        except Exception as exc:  # a failing peer must not lose the rows above
            section.notes.append(f"peer failed: {type(exc).__name__}: {exc}")
    section.targets += [
        check("n = 1000, 2-D, align,laplace", r1000["time"]["median"], 0.05, kind="time"),
        check(f"n = {big}, 2-D", rbig["time"]["median"], 1.0, kind="time"),
        check("n = 1000, 3-D, 3 spheres", r3d["time"]["median"], 0.1, kind="time"),
    ]
    if large:
        top = max(large)
        section.targets += [
            _top_target(top, measured, stopped),
            check(f"time exponent n = {size_label(big)} .. {size_label(top)}",
                  _exponent(measured, big, top), 1.15, op="<=", kind="float")]
    if field_sizes:
        top, low = max(field_sizes), min(field_sizes)
        done = all(fields[K]["ok"] for K in field_sizes)
        section.targets += [
            check_flag(f"K = {', '.join(map(str, field_sizes))} discs: a clear local optimum",
                       done),
            check(f"n = 1000, K = {top} discs", fields[top]["time"]["median"]
                  if fields[top]["ok"] else None, 5.0, kind="time"),
            check(f"time K = {top} / K = {low} (about linear)",
                  ratio(fields[top]["time"]["median"], fields[low]["time"]["median"])
                  if done else None, 1.5 * top / low, op="<=", kind="ratio")]
    section.targets += [
        check("process with / without obstacles", process, 1.5, kind="ratio"),
        check("peer objective agreement (relative)", agreement, 1e-6, op="<=", kind="sci"),
        check("speed-up over the cvxpy peer", speedup, 20.0, op=">=", kind="ratio"),
    ]
    section.notes.append("the default pipeline align,laplace,arap on the same edits: "
                         "section constraints-arap")
    return section
