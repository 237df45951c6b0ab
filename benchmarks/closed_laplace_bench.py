"""The ``closed-laplace`` section: laplace on a loop with position constraints only.

Input: the ``closed`` section's loop (an ellipse with a third harmonic), n
samples, samples 0, n/4 and n/2 moved (hard targets). Rows, timed
interleaved in one run:

* ``laplace_constrained`` on the loop (the direct cyclic banded solve,
  uniform and scale weights);
* the same samples as an open path (:class:`laptraj.LaplaceSystem`: the
  closed form for uniform weights, the banded augmented solve for scale);
* the loop through Clarabel (the path every loop took before), up to
  ``clarabel_up_to`` samples, with the largest difference from the direct
  solve relative to the edit.
"""

from __future__ import annotations

import numpy as np

from benchmarks.closed_bench import _loop
from benchmarks.common import Column, Section, check, fit_exponent, time_group

NAME = "closed-laplace"
TITLE = "laplace on a closed loop with position constraints: direct cyclic banded solve"

COLUMNS = [
    Column.shared("case"),
    Column.shared("n"),
    Column.shared("time"),
    Column("ratio", "x open", "ratio"),
    Column("figure", "diff / edit", "sci"),
    Column.shared("note"),
]


def _calls(reference, system, fixed, targets, problem) -> dict:
    """The timed calls: the loop's direct solve, the open path, Clarabel (``problem``)."""
    from laptraj.solvers import qp
    from laptraj.solvers.constrained import laplace_constrained
    from laptraj.solvers.laplace import LaplaceSystem

    fns = {}
    for weights in ("uniform", "scale"):
        fns[f"closed {weights}"] = (lambda w=weights: laplace_constrained(
            reference, system, weights=w))
        fns[f"open {weights}"] = (lambda w=weights: LaplaceSystem(
            reference, fixed, weights=w, response=False).solve(targets))
    if problem is not None:
        qp.clarabel()
        fns["clarabel uniform"] = lambda: qp.solve_clarabel(problem)
    return fns


def run(*, sizes=(1_000, 10_000, 100_000), budget: float = 1.0,
        clarabel_up_to: int = 10_000) -> Section:
    """Run the section."""
    import io

    from laptraj import Trajectory, read_constraints, resolve
    from laptraj.solvers import qp
    from laptraj.solvers.constrained import coefficients, laplace_constrained

    section = Section(NAME, TITLE, columns=COLUMNS)
    scale_ratios, direct_times, speedups = [], [], []
    for n in sizes:
        reference, _, fixed = _loop(n)
        targets = reference[fixed] + np.array([[0.1, 0.0], [0.0, 0.3], [-0.1, 0.1]])
        text = "closed: true\nconstraints:\n" + "".join(
            f"  - {{index: {int(i)}, position: [{float(c[0])!r}, {float(c[1])!r}]}}\n"
            for i, c in zip(fixed, targets, strict=True))
        system = resolve(read_constraints(io.StringIO(text), "c.yaml"),
                         Trajectory(("x", "y"), reference, None))
        a, b = coefficients(reference, "uniform", True)
        problem = qp.Problem(reference, a, b, np.ones(n, dtype=bool), closed=True,
                             fixed=system.indices, fixed_targets=system.targets)
        with_clarabel = n <= clarabel_up_to
        fns = _calls(reference, system, fixed, targets, problem if with_clarabel else None)
        timings = time_group(fns, budget=budget, min_repeats=3)
        direct, _ = laplace_constrained(reference, system)
        edit = float(np.abs(direct - reference).max())
        for weights in ("uniform", "scale"):
            closed_t, open_t = timings[f"closed {weights}"], timings[f"open {weights}"]
            ratio = closed_t.median / open_t.median
            section.rows.append({"case": f"loop, direct ({weights})", "n": n,
                                 "time": closed_t.as_dict(), "ratio": ratio, "figure": None,
                                 "note": f"open path: {open_t.median * 1e3:.3g} ms"})
            if weights == "scale":
                scale_ratios.append(ratio)
            else:
                direct_times.append(closed_t.median)
        if with_clarabel:
            points, _ = qp.solve_clarabel(problem)
            points[system.indices] = system.targets
            diff = float(np.abs(points - direct).max()) / edit
            t = timings["clarabel uniform"]
            speedups.append(t.median / timings["closed uniform"].median)
            section.rows.append({"case": "loop, Clarabel (uniform)", "n": n,
                                 "time": t.as_dict(),
                                 "ratio": t.median / timings["open uniform"].median,
                                 "figure": diff,
                                 "note": f"direct solve {speedups[-1]:.1f}x faster"})
    section.targets += [
        check("loop direct / open banded time (scale weights, worst)", max(scale_ratios), 6.0,
              op="<=", kind="ratio"),
        check("loop direct solve time: exponent in n", fit_exponent(sizes, direct_times), 1.15,
              op="<=", kind="float"),
    ]
    if speedups:
        section.targets.append(check("Clarabel / direct time on the loop (worst)",
                                     min(speedups), 3.0, op=">=", kind="ratio"))
    return section
