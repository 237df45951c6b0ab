"""The ``replan`` section: a replanning loop on a LASA demo.

Input: LASA ``GShape`` demo 0 (n = 1000, d = 2); the start, a via point
(sample 600, pushed by (0, -3)) and the goal are constrained, and the goal
moves a little every step (``steps`` steps). Rows:

* a fresh ``align`` + ``laplace`` call per step (what a caller without an
  Editor pays), and ``Editor.solve`` for ``align,laplace`` (per-step
  median and worst);
* ``Editor.solve`` with ``arap`` warm-started from the previous plan
  (median, mean and worst), against a cold ``laptraj.edit`` of the last
  step (costs compared);
* ``laptraj replan`` through a pipe: one JSON line in, one plan out, the
  round trip per update measured by the writer.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from benchmarks.common import Column, Section, check

NAME = "replan"
TITLE = "replan: moving goal on a LASA demo (n = 1000, d = 2)"
SHAPE, DEMO = "GShape", 0

COLUMNS = [
    Column.shared("case"),
    Column("steps", "steps", "int"),
    Column("median", "per step median", "time"),
    Column("mean", "mean", "time"),
    Column("worst", "worst", "time"),
    Column.shared("note"),
]


def _goals(points: np.ndarray, steps: int) -> np.ndarray:
    s = np.arange(1, steps + 1)
    drift = np.column_stack([0.002 * s, 0.5 * np.sin(s / 50.0)])
    return points[-1] + drift


def _row(section: Section, case: str, times, note: str = "") -> dict:
    times = np.asarray(times)
    row = {"case": case, "steps": len(times), "median": float(np.median(times)),
           "mean": float(times.mean()), "worst": float(times.max()), "note": note}
    section.rows.append(row)
    return row


def _loop(solve, goals) -> list[float]:
    return _timed_loop(solve, goals)[0]


def _timed_loop(solve, goals) -> tuple[list[float], str]:
    """Wall time of every step, and the process's CPU time per step as a note (on a
    shared machine, a figure that waiting for a core does not inflate)."""
    out = []
    cpu = time.process_time()
    for goal in goals:
        start = time.perf_counter()
        solve(goal)
        out.append(time.perf_counter() - start)
    per_step = (time.process_time() - cpu) / max(len(goals), 1)
    return out, f"CPU {per_step * 1e6:.0f} us per step"


def _pipe(points: np.ndarray, goals: np.ndarray) -> list[float]:
    """Round trips through ``laptraj replan`` in a subprocess (align,laplace)."""
    with tempfile.TemporaryDirectory() as folder:
        ref = os.path.join(folder, "ref.csv")
        spec = os.path.join(folder, "spec.yaml")
        np.savetxt(ref, points, delimiter=",", header="x,y", comments="")
        with open(spec, "w") as f:
            f.write(f"constraints:\n  - {{index: 0, position: {points[0].tolist()}}}\n"
                    "  - {index: 600, offset: [0.0, -3.0]}\n"
                    f"  - {{index: -1, position: {points[-1].tolist()}}}\n")
        proc = subprocess.Popen(
            [sys.executable, "-m", "laptraj_cli.main", "replan", ref, "-c", spec,
             "--stages", "align,laplace"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            text=True, bufsize=1)
        times = []
        try:
            for goal in goals:
                line = json.dumps({"targets": {"-1": goal.tolist()}}) + "\n"
                start = time.perf_counter()
                proc.stdin.write(line)
                proc.stdin.flush()
                reply = proc.stdout.readline()
                times.append(time.perf_counter() - start)
                if not reply:
                    raise RuntimeError("laptraj replan ended early")
        finally:
            proc.stdin.close()
            proc.wait(timeout=60)
    return times[1:]  # the first answer includes the set-up


def run(*, steps: int = 1000, arap_steps: int = 1000, pipe_steps: int = 500) -> Section:
    """Run the section."""
    import laptraj
    from laptraj.editor import Editor
    from laptraj.solvers.arap import arap_cost
    from tests.lasa import lasa_demo

    section = Section(NAME, TITLE, columns=COLUMNS)
    points, _ = lasa_demo(SHAPE, DEMO)
    goals = _goals(points, steps)
    start, via = points[0], points[600] + [0.0, -3.0]
    idx = [0, 600, len(points) - 1]

    def fresh(goal):
        targets = np.array([start, via, goal])
        aligned, _ = laptraj.align(points, idx, targets)
        laptraj.laplace(aligned, idx, targets)

    editor = Editor(points, idx, stages=("align", "laplace"))
    fresh_row = _row(section, "fresh align + laplace call", _loop(fresh, goals[: steps // 4]))
    ed_times, ed_cpu = _timed_loop(lambda g: editor.solve([start, via, g]), goals)
    ed_row = _row(section, "Editor.solve, align,laplace", ed_times)
    warm = Editor(points, idx)
    arap_goals = goals[:arap_steps]
    arap_times, arap_cpu = _timed_loop(lambda g: warm.solve([start, via, g]), arap_goals)
    arap_row = _row(section, "Editor.solve, align,laplace,arap (warm start)", arap_times)
    last = warm.solve([start, via, arap_goals[-1]])
    cold = laptraj.edit(points, idx, [start, via, arap_goals[-1]])
    ratio = arap_cost(last, cold.reference) / arap_cost(cold.points, cold.reference)
    arap_row["note"] = f"last step's cost / a cold edit's: {ratio:.6f}; {arap_cpu}"
    pipe_row = _row(section, "laptraj replan through a pipe (align,laplace)",
                    _pipe(points, goals[:pipe_steps]), "JSON line in, plan (JSON) out")
    ed_row["note"] = (f"{fresh_row['median'] / ed_row['median']:.1f}x faster than a fresh "
                      f"call; {ed_cpu}")
    section.targets += [
        check("Editor align,laplace per step (median)", ed_row["median"], 60e-6, kind="time"),
        check("Editor with warm arap per step (mean)", arap_row["mean"], 2e-3, kind="time"),
        check("warm-start cost / cold cost", ratio, 1.0 + 1e-9, op="<=", kind="float"),
        check("replan round trip through a pipe (median)", pipe_row["median"], 1e-3,
              kind="time"),
    ]
    return section
