"""The ``closed`` section: ARAP and retime on a closed path (``closed: true``).

Input: a smooth loop (an ellipse with a third harmonic), n samples, samples
0, n/4 and n/2 held, sample n/4's neighbourhood pushed outwards by a
periodic bump. Rows:

* relaxed ARAP on the loop (``closed=True``: terms at every sample, the
  cyclic band) and on the same samples as an open path, time, iterations
  and time per iteration (one damped banded solve each); the ratio closed /
  open per iteration (the cyclic band is 5d - 1 wide against 3d - 1: about
  3x the factorization work) and the scaling of the closed time per
  iteration with n (should be linear);
* the periodic quintic retime of the loop (one lap), with the jumps of
  velocity and acceleration across the wrap relative to their peaks.
"""

from __future__ import annotations

import numpy as np

from benchmarks.common import Column, Section, Timing, check, fit_exponent, size_label

NAME = "closed"
TITLE = "closed paths: relaxed ARAP on a loop (cyclic band) and a periodic retime lap"

COLUMNS = [
    Column.shared("case"),
    Column.shared("n"),
    Column.shared("time"),
    Column("iterations", "iterations", "int"),
    Column("per_iteration", "per iteration", "time"),
    Column("figure", "figure", "sci"),
    Column.shared("note"),
]


def _loop(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    reference = np.column_stack([2 * np.cos(t) + 0.3 * np.cos(3 * t), np.sin(t)])
    i = np.arange(n)
    distance = np.minimum(np.abs(i - n // 4), n - np.abs(i - n // 4))
    start = reference.copy()
    start[:, 1] += 0.3 * np.exp(-((distance / (n / 10)) ** 2))
    return reference, start, np.array([0, n // 4, n // 2])


def _arap_row(section, case, n, reference, start, fixed, closed, repeats) -> dict:
    import time

    from laptraj.solvers.arap import arap

    times, report = [], None
    for _ in range(repeats):
        began = time.perf_counter()
        _, report = arap(start, reference, fixed, closed=closed, full_output=True)
        times.append(time.perf_counter() - began)
    timing = Timing.of(times)
    per = timing.median / report.iterations
    row = {"case": case, "n": n, "time": timing.as_dict(), "iterations": report.iterations,
           "per_iteration": per, "figure": report.cost_end,
           "note": f"cost {report.cost_start:.3g} -> {report.cost_end:.3g}, {report.stop}"}
    section.rows.append(row)
    return row


def run(*, sizes=(1_000, 10_000, 100_000), repeats: int = 3, retime_n: int = 10_000) -> Section:
    """Run the section."""
    from laptraj.retime import retime

    section = Section(NAME, TITLE, columns=COLUMNS)
    ratios, closed_per = [], []
    for n in sizes:
        reference, start, fixed = _loop(n)
        count = repeats if n <= 10_000 else 1
        opened = _arap_row(section, "arap relaxed, open", n, reference, start, fixed, False,
                           count)
        looped = _arap_row(section, "arap relaxed, closed", n, reference, start, fixed, True,
                           count)
        ratios.append(looped["per_iteration"] / opened["per_iteration"])
        closed_per.append(looped["per_iteration"])
        looped["note"] += f"; per iteration {ratios[-1]:.2f}x the open path's"
    exponent = fit_exponent(sizes, closed_per)

    reference, _, _ = _loop(retime_n)
    import time

    began = time.perf_counter()
    lap = retime(reference, duration=10.0, dt=1e-3, closed=True)
    spent = time.perf_counter() - began
    v, a = lap.velocities, lap.accelerations
    jump_v = float(np.abs(v[-1] - v[0]).max() / np.abs(v).max())
    jump_a = float(np.abs(a[-1] - a[0]).max() / np.abs(a).max())
    section.rows.append({"case": "retime quintic, closed (one lap, dt = 1 ms)", "n": retime_n,
                         "time": Timing.of([spent]).as_dict(), "iterations": None,
                         "per_iteration": None, "figure": max(jump_v, jump_a),
                         "note": f"wrap jump / peak: velocity {jump_v:.1e}, "
                                 f"acceleration {jump_a:.1e}"})
    largest = size_label(max(sizes))
    section.targets += [
        check(f"closed / open time per ARAP iteration (worst, n up to {largest})", max(ratios),
              4.0, op="<=", kind="ratio"),
        check("closed ARAP time per iteration: exponent in n", exponent, 1.15, op="<=",
              kind="float"),
        check("periodic retime: v and a jump across the wrap / peak", max(jump_v, jump_a),
              1e-9, op="<=", kind="sci"),
    ]
    return section
