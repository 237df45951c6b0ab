"""The ``laplace`` section: Laplacian editing (eq 14), hard and soft, against peers.

Problem at every n: the smooth random-walk-like path of
:func:`benchmarks.reference.smooth_path` (d = 3, the same curve sampled at
n points), three constraints (start, middle, end moved by seeded offsets
of size 1-2), uniform weights, endpoint rows kept; soft mode uses
``omega = SOFT_OMEGA``.

Per n and mode: laptraj's :func:`laptraj.laplace`, the naive solve (eq 14
through the normal equations, :func:`benchmarks.reference.naive_penalty`)
and, for hard constraints, the normal equations after eliminating the
constraints (:func:`benchmarks.reference.naive_eliminated`). Figures: median
time with spread, peak traced memory, the relative error
``max |P' - P'_ref| / max |P'_ref - P|`` against the exact reference, and
the speed and error ratios of each peer to laptraj. Reference:
``tests/oracles.py::piecewise_cubic_laplace`` (hard and soft constraints),
cross-checked in every run against
:func:`benchmarks.reference.piecewise_cubic_solve`, the same structural idea
written independently (hard mode), and against a dense SVD solve at small n
in the tests.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

from benchmarks import reference as ref
from benchmarks.common import (
    Column,
    Section,
    check,
    fit_exponent,
    format_value,
    peak_memory,
    ratio,
    relative_error,
    size_label,
    time_call,
    time_group,
)

NAME = "laplace"
TITLE = "laplace: Laplacian editing (eq 14), d = 3, 3 constraints, uniform weights"
SOFT_OMEGA = 100.0
FULL_SIZES = (1_000, 10_000, 100_000, 1_000_000)
QUICK_SIZES = (1_000, 10_000, 100_000)

#: Short names of the exact references in the table.
REFERENCES = {"hard": "oracle", "soft": "oracle"}

COLUMNS = [
    Column("mode", "mode"),
    Column("n", "n", "int"),
    Column("method", "method"),
    Column("time", "time median [min, max] xreps", "timing"),
    Column("peak_memory", "peak mem", "bytes"),
    Column("rel_error", "rel. error", "sci"),
    Column("speed_ratio", "t/t_laptraj", "ratio"),
    Column("error_ratio", "err/err_laptraj", "ratio"),
    Column("reference", "reference"),
]


def _oracle(points, indices, targets, **options):
    from tests.oracles import piecewise_cubic_laplace

    return piecewise_cubic_laplace(points, indices, targets, **options)


def run(sizes: Sequence[int] = FULL_SIZES, *, budget: float = 1.5, min_repeats: int = 3,
        align_repeats: int = 300, memory: bool = True) -> Section:
    """Run the section.

    Parameters
    ----------
    sizes : sequence of int
        Numbers of samples.
    budget : float
        Seconds of timed repetitions per figure (at least ``min_repeats``).
    align_repeats : int
        Repetitions of the n = 1000 align + laplace timing.
    memory : bool
        Also measure peak traced memory (one extra untimed call each).
    """

    started = time.perf_counter()
    section = Section(NAME, TITLE, columns=COLUMNS)
    reference_check = []
    medians: dict[tuple[str, str], list[float]] = {}
    for n in sizes:
        points = ref.smooth_path(n)
        indices, targets = ref.three_constraints(points)
        exact_hard = _oracle(points, indices, targets)
        # The two independent references must agree (hard mode).
        cross = ref.piecewise_cubic_solve(points, indices, targets, hard=True)
        reference_check.append({"n": n, "agreement": relative_error(cross, exact_hard, points)})
        exact_soft = _oracle(points, indices, targets, hard=False, omega=SOFT_OMEGA)
        for mode, exact, ref_name in (
            ("hard", exact_hard, REFERENCES["hard"]),
            ("soft", exact_soft, REFERENCES["soft"]),
        ):
            hard = mode == "hard"
            solvers = _solvers(points, indices, targets, hard)
            errors = {}
            for method, solve in solvers.items():
                result = solve()  # also the warm-up call
                errors[method] = relative_error(result, exact, points)
                del result
            timings = time_group(solvers, budget=budget * len(solvers),
                                 min_repeats=min_repeats, warmup=False)
            base = "laptraj"
            for method, solve in solvers.items():
                timing = timings[method]
                section.rows.append({
                    "mode": mode,
                    "n": n,
                    "method": method,
                    "time": timing.as_dict(),
                    "peak_memory": peak_memory(solve) if memory else None,
                    "rel_error": errors[method],
                    "speed_ratio": None if method == base else ratio(
                        timing.median, timings[base].median),
                    "error_ratio": None if method == base else ratio(
                        errors[method], errors[base]),
                    "reference": ref_name,
                })
                medians.setdefault((mode, method), []).append(timing.median)

    exponents = {
        f"{mode} {method}": fit_exponent(list(sizes), times)
        for (mode, method), times in medians.items()
    }
    align = _align_laplace(align_repeats)
    section.summary = {
        "exponents": exponents,
        "sizes": list(sizes),
        "reference_agreement_hard": reference_check,
        "align_laplace_n1000": align,
        "soft_omega": SOFT_OMEGA,
    }
    _targets(section, sizes, exponents, align)
    section.notes += [
        f"Scaling exponent (slope of log time vs log n over n = {sizes[0]}..{sizes[-1]}): "
        + ", ".join(f"{k}: {format_value(v, 'float')}" for k, v in exponents.items()),
        "align + laplace, n = 1000, d = 3, in-process: "
        f"{format_value(align['direct'], 'timing')}; through laptraj.edit (pipeline): "
        f"{format_value(align['pipeline'], 'timing')}",
        "Two independent exact references agree (hard mode, max relative difference): "
        + ", ".join(f"n={c['n']}: {c['agreement']:.1e}" for c in reference_check),
        f"soft rows: omega = {SOFT_OMEGA:g}; 'naive eq14 NE' = [L; omega S] x = [Delta; omega C] "
        "through (A^T A) x = A^T b with scipy.sparse.linalg.spsolve (hard: omega = 1e9); "
        "'naive elim. NE' = constraints eliminated, then normal equations + spsolve.",
        "reference: 'oracle' = tests/oracles.py piecewise_cubic_laplace (hard and soft); "
        "benchmarks/reference.py piecewise_cubic_solve, written independently, is the "
        "cross-check above.",
        "rel. error = max |P' - P'_ref| / max |P'_ref - P| (relative to the edit's size); "
        "peak mem = tracemalloc peak (numpy buffers; SuperLU's private memory not counted).",
    ]
    section.seconds = time.perf_counter() - started
    return section


def _solvers(points, indices, targets, hard: bool) -> dict:
    """The solvers compared in one mode: laptraj first, then the peers."""
    import laptraj

    solvers = {
        "laptraj": lambda: laptraj.laplace(points, indices, targets, hard=hard,
                                           omega=SOFT_OMEGA),
    }
    if hard:
        solvers["naive eq14 NE w=1e9"] = lambda: ref.naive_penalty(
            points, indices, targets, omega=ref.HARD_PENALTY)
        solvers["naive elim. NE"] = lambda: ref.naive_eliminated(points, indices, targets)
    else:
        solvers["naive eq14 NE"] = lambda: ref.naive_penalty(
            points, indices, targets, omega=SOFT_OMEGA)
    return solvers


def _align_laplace(repeats: int) -> dict:
    """align + laplace at n = 1000, d = 3: direct calls and the pipeline function."""
    import laptraj

    points = ref.smooth_path(1000)
    indices, targets = ref.three_constraints(points)

    def direct():
        aligned, _ = laptraj.align(points, indices, targets)
        return laptraj.laplace(aligned, indices, targets)

    def pipeline():
        return laptraj.edit(points, indices, targets, stages=("align", "laplace")).points

    budget = 1e9  # fixed repetition count: min_repeats == max_repeats
    return {
        "direct": time_call(direct, budget=budget, min_repeats=repeats,
                            max_repeats=repeats).as_dict(),
        "pipeline": time_call(pipeline, budget=budget, min_repeats=repeats,
                              max_repeats=repeats).as_dict(),
    }


def _row(section: Section, mode: str, n: int, method: str = "laptraj") -> dict | None:
    for row in section.rows:
        if (row["mode"], row["n"], row["method"]) == (mode, n, method):
            return row
    return None


def _targets(section: Section, sizes, exponents, align) -> None:
    t = section.targets
    for mode in ("hard", "soft"):
        big = _row(section, mode, 1_000_000)
        mid = _row(section, mode, 100_000)
        t.append(check(f"{mode} n=1e6 time", big and big["time"]["median"], 1.0, unit="s",
                       kind="time"))
        t.append(check(f"{mode} n=1e6 rel. error", big and big["rel_error"], 1e-3, kind="sci"))
        t.append(check(f"{mode} n=1e5 rel. error", mid and mid["rel_error"], 1e-6, kind="sci"))
        exp_note = "" if max(sizes) >= 1_000_000 else f"fitted over n <= {max(sizes)}"
        t.append(check(f"{mode} scaling exponent", exponents.get(f"{mode} laptraj"), 1.15,
                       note=exp_note))
        naive = "naive eq14 NE" + (" w=1e9" if mode == "hard" else "")
        for n in sizes:
            row = _row(section, mode, n, naive)
            t.append(check(f"{mode} n={size_label(n)} faster than naive (t_naive/t_laptraj)",
                           row and row["speed_ratio"], 1.0, op=">", kind="ratio"))
    t.append(check("align+laplace n=1000 d=3 in-process", align["direct"]["median"], 1e-3,
                   unit="s", kind="time"))
