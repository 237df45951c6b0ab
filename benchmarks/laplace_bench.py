"""The ``laplace`` section: Laplacian editing (eq 14), hard and soft, against peers.

Problem at every n: the smooth random-walk-like path of
:func:`benchmarks.reference.smooth_path` (d = 3, the same curve sampled at
n points), three constraints (start, middle, end moved by seeded offsets
of size 1-2), uniform weights, endpoint rows kept; soft mode uses
``omega = SOFT_OMEGA``.

Per n and mode: laptraj's :func:`laptraj.laplace` (the closed form for
uniform weights), the banded augmented solve it used before for the same
problem (``LaplaceSystem(..., method="banded")``, still the path for
scale-dependent weights), the naive solve (eq 14 through the normal
equations, :func:`benchmarks.reference.naive_penalty`) and, for hard
constraints, the normal equations after eliminating the constraints
(:func:`benchmarks.reference.naive_eliminated`). The floor row is one array
pass over the same data, ``P + D`` (reference plus laptraj's displacement,
allocating the result as laptraj does), timed in the same run in CPU time in a
pair with laptraj alone, the two alternated call by call after one untimed call
each (:func:`_floor_pair`), so that both allocate their result in the same
memory state; laptraj's floor ratio is the pair's (the two pair rows' times are
CPU time, every other row's wall time). Figures: median time with
spread, peak traced memory and its ratio to the output array, the relative
error ``max |P' - P'_ref| / max |P'_ref - P|`` against the exact
reference, and the speed and error ratios of each peer to laptraj.
Reference: ``tests/exact.py`` (the optimum in exact rational arithmetic, at
every 1/1000 of the samples and around each constraint), cross-checked in
every run against ``tests/oracles.py::piecewise_cubic_laplace`` and
:func:`benchmarks.reference.piecewise_cubic_solve` (hard mode), and against a
dense SVD solve at small n in the tests.

Scale-dependent weights (mode ``hard scale`` / ``soft scale``): laptraj on
the same problem with ``weights="scale"`` (the reduction to the constrained
samples), time and memory; no exact reference exists for these weights, so
the error column is the difference from the augmented banded solve with
refinement. The reduction's accuracy against the exact reference is its
uniform-weight row ``laptraj reduced``.
"""

from __future__ import annotations

import gc
import math
import resource
import time
from collections.abc import Sequence

import numpy as np

import laptraj
from benchmarks import reference as ref
from benchmarks.common import (
    Column,
    Section,
    Timing,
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
REFERENCES = {"hard": "exact", "soft": "exact"}

COLUMNS = [
    Column("mode", "mode"),
    Column.shared("n"),
    Column.shared("method"),
    Column.shared("time"),
    Column("peak_memory", "peak mem", "bytes"),
    Column("rel_error", "rel. error", "sci"),
    Column("memory_ratio", "mem/out", "ratio"),
    Column("floor_ratio", "t/t_floor", "ratio"),
    Column("speed_ratio", "t/t_laptraj", "ratio"),
    Column("error_ratio", "err/err_laptraj", "ratio"),
    Column("reference", "reference"),
]


#: Name of the array-pass floor row (CPU time, in the pair with laptraj).
FLOOR = "floor: P + D (CPU, paired)"
#: laptraj timed in the pair with the floor, CPU time (its floor ratio).
PAIRED = "laptraj (CPU, paired with floor)"


def _oracle(points, indices, targets, **options):
    from tests.oracles import piecewise_cubic_laplace

    return piecewise_cubic_laplace(points, indices, targets, **options)


def _exact(points, indices, targets, **options):
    """The exact optimum at every 1/1000 of the samples and around each constraint."""
    from tests.exact import exact_laplace

    n = len(points)
    near = np.concatenate([indices + o for o in (-2, -1, 0, 1, 2)])
    samples = np.unique(np.concatenate([np.arange(0, n, max(1, n // 1000)),
                                        near[(near >= 0) & (near < n)], [n - 1]]))
    return exact_laplace(points, indices, targets, samples=samples, **options)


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

    section = Section(NAME, TITLE, columns=COLUMNS)
    reference_check = []
    floor_pairs: list[dict] = []
    medians: dict[tuple[str, str], list[float]] = {}
    for n in sizes:
        points = ref.smooth_path(n)
        indices, targets = ref.three_constraints(points)
        exact_oracle = _oracle(points, indices, targets)
        # The three references must agree (hard mode).
        cross = ref.piecewise_cubic_solve(points, indices, targets, hard=True)
        samples, exact_hard = _exact(points, indices, targets)
        reference_check.append({
            "n": n,
            "agreement": relative_error(cross, exact_oracle, points),
            "oracle_vs_exact": relative_error(exact_oracle[samples], exact_hard,
                                              points[samples]),
        })
        del cross, exact_oracle
        _, exact_soft = _exact(points, indices, targets, hard=False, omega=SOFT_OMEGA)
        for mode, exact, ref_name in (
            ("hard", exact_hard, REFERENCES["hard"]),
            ("soft", exact_soft, REFERENCES["soft"]),
        ):
            hard = mode == "hard"
            solvers = _solvers(points, indices, targets, hard)
            errors = {}
            for method, solve in solvers.items():
                result = solve()  # also the warm-up call
                errors[method] = relative_error(result[samples], exact, points[samples])
                del result
            timings = time_group(solvers, budget=budget * len(solvers),
                                 min_repeats=min_repeats, warmup=False)
            # The floor: one array pass over the same data, P + D, timed against laptraj
            # alone (see _floor_pair).
            displacement = laptraj.laplace(points, indices, targets, hard=hard,
                                           omega=SOFT_OMEGA) - points
            solvers[FLOOR] = lambda p=points, dp=displacement: p + dp
            pair, pair_notes = _floor_pair(solvers["laptraj"], solvers[FLOOR], budget,
                                           min_repeats)
            timings[FLOOR], timings[PAIRED] = pair[FLOOR], pair["laptraj"]
            solvers[PAIRED] = solvers["laptraj"]
            floor_pairs.append({"mode": mode, "n": n, **pair_notes})
            peaks: dict[str, int | None] = {}
            for method, solve in solvers.items():
                # The paired row is the same call as laptraj's: the same peak.
                peaks[method] = peaks["laptraj"] if method == PAIRED else (
                    peak_memory(solve) if memory else None)
                _add_row(section, mode, n, method, timings, errors, ref_name, peaks[method],
                         points.nbytes)
                if method != PAIRED:
                    medians.setdefault((mode, method), []).append(timings[method].median)
            del displacement, solvers
        for mode in ("hard scale", "soft scale"):
            hard = mode == "hard scale"

            def scale(hard=hard, points=points, indices=indices, targets=targets):
                return laptraj.laplace(points, indices, targets, hard=hard, omega=SOFT_OMEGA,
                                       weights="scale")

            # No exact reference for these weights: the augmented banded solve with
            # refinement (the path before the reduction) is the comparison.
            augmented = laptraj.LaplaceSystem(points, indices, hard=hard, omega=SOFT_OMEGA,
                                              weights="scale", method="banded",
                                              refine_from=0).solve(targets)
            agreement = relative_error(scale(), augmented, points)
            del augmented
            timing = time_group({"laptraj": scale}, budget=budget, min_repeats=min_repeats)
            _add_row(section, mode, n, "laptraj", timing, {"laptraj": agreement},
                     "banded aug.", peak_memory(scale) if memory else None, points.nbytes)
            medians.setdefault((mode, "laptraj"), []).append(timing["laptraj"].median)

    exponents = {
        f"{mode} {method}": fit_exponent(list(sizes), times)
        for (mode, method), times in medians.items() if method != FLOOR
    }
    align = _align_laplace(align_repeats)
    section.summary = {
        "exponents": exponents,
        "sizes": list(sizes),
        "reference_agreement_hard": reference_check,
        "align_laplace_n1000": align,
        "soft_omega": SOFT_OMEGA,
        "floor_pairs": floor_pairs,
    }
    _targets(section, sizes, exponents, align)
    section.notes += [
        f"Scaling exponent (slope of log time vs log n over n = {sizes[0]}..{sizes[-1]}): "
        + ", ".join(f"{k}: {format_value(v, 'float')}" for k, v in exponents.items()),
        "align + laplace, n = 1000, d = 3, in-process: "
        f"{format_value(align['direct'], 'timing')}; through laptraj.edit (pipeline): "
        f"{format_value(align['pipeline'], 'timing')}",
        "Exact references agree (hard mode, max relative difference; oracle vs "
        "piecewise_cubic_solve / oracle vs exact rationals): "
        + ", ".join(f"n={c['n']}: {c['agreement']:.1e} / {c['oracle_vs_exact']:.1e}"
                    for c in reference_check),
        f"soft rows: omega = {SOFT_OMEGA:g}; 'naive eq14 NE' = [L; omega S] x = [Delta; omega C] "
        "through (A^T A) x = A^T b with scipy.sparse.linalg.spsolve (hard: omega = 1e9); "
        "'naive elim. NE' = constraints eliminated, then normal equations + spsolve.",
        "reference: 'exact' = tests/exact.py, the optimum in exact rational arithmetic "
        "(hard and soft), at every 1/1000 of the samples and around each constraint; "
        "tests/oracles.py piecewise_cubic_laplace and benchmarks/reference.py "
        "piecewise_cubic_solve are the cross-checks above.",
        f"'{FLOOR}' = one array pass over the same data, P + D (reference plus laptraj's "
        "displacement, allocating the (n, d) result as laptraj does), timed in CPU time "
        f"(process_time) in a pair with laptraj alone ('{PAIRED}'): one untimed call "
        "each, then the two alternated call by call, so that each allocates its result "
        "right after the other's was freed (the same memory state). t/t_floor (laptraj's "
        "rows only) = the pair's CPU median of laptraj over the floor's. Pair figures "
        "(CPU medians in the rows; wall medians and minor page faults per call, laptraj / "
        "floor): "
        + "; ".join(f"{p['mode']} n={size_label(p['n'])}: wall "
                    f"{format_value(p['laptraj_wall_median'], 'time')} / "
                    f"{format_value(p['floor_wall_median'], 'time')}, faults "
                    f"{p['laptraj_page_faults_per_call']:.0f} / "
                    f"{p['floor_page_faults_per_call']:.0f}" for p in floor_pairs)
        + ". Before, the floor was one more member of the peers' round robin, whose "
        "large allocations and frees left its result on fresh pages (page faults and "
        "the kernel's zeroing) in some blocks and not others (5.85 against 3.31 ms in "
        "one run), and at a load above the two cores the wall time of a call of "
        "several ms includes preemption that a 3 ms call mostly escapes. "
        "mem/out = peak traced memory over the size of the output array.",
        "'laptraj banded' = the banded augmented solve on the same problem (the uniform-"
        "weight path before the closed form; the path for scale-dependent weights); "
        "'laptraj reduced' = the reduction to the constrained samples (tridiagonal solves "
        "per stretch, a k-unknown knot system, refinement; the path for scale-dependent "
        "weights) on the same uniform-weight problem, against the exact reference.",
        "'hard scale'/'soft scale' = laptraj with weights='scale' (the reduction); no exact "
        "reference exists for these weights: rel. error is against the augmented banded "
        "solve with refinement ('banded aug.').",
        "rel. error = max |P' - P'_ref| / max |P'_ref - P| (relative to the edit's size); "
        "peak mem = tracemalloc peak (numpy buffers; SuperLU's private memory not counted).",
    ]
    return section


def _solvers(points, indices, targets, hard: bool) -> dict:
    """The solvers compared in one mode: laptraj first, then the peers."""
    solvers = {
        "laptraj": lambda: laptraj.laplace(points, indices, targets, hard=hard,
                                           omega=SOFT_OMEGA),
        "laptraj banded": lambda: laptraj.LaplaceSystem(
            points, indices, hard=hard, omega=SOFT_OMEGA, method="banded").solve(targets),
        "laptraj reduced": lambda: laptraj.LaplaceSystem(
            points, indices, hard=hard, omega=SOFT_OMEGA, method="reduced",
            response=False).solve(targets),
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


def _floor_pair(solve, floor, budget: float, min_repeats: int, max_repeats: int = 50):
    """laptraj and the ``P + D`` floor alternated call by call, in CPU time.

    Each is called once untimed, then the two take turns: every call allocates its
    ``(n, d)`` result right after the other's result was freed, so both find the
    allocator and the pages in the same state. Both are single-threaded numpy
    (laptraj's products stay below OpenBLAS's threading size), so CPU time
    (:func:`time.process_time`, every thread of the process) is their work
    without the time the shared host's scheduler gives to other processes (at a
    load above the core count a call of several milliseconds is often preempted
    part way, a shorter one less often). Returns the CPU timings, and the wall
    medians and minor page faults per call of each, for the notes.
    """
    fns = {"laptraj": solve, FLOOR: floor}
    for fn in fns.values():
        fn()
    cpu: dict[str, list[float]] = {name: [] for name in fns}
    wall: dict[str, list[float]] = {name: [] for name in fns}
    faults = dict.fromkeys(fns, 0)
    repeats = max_repeats
    enabled = gc.isenabled()
    gc.disable()
    try:
        while len(cpu[FLOOR]) < repeats:
            for name, fn in fns.items():
                minflt = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
                start_wall, start = time.perf_counter(), time.process_time()
                fn()
                cpu[name].append(time.process_time() - start)
                wall[name].append(time.perf_counter() - start_wall)
                faults[name] += resource.getrusage(resource.RUSAGE_SELF).ru_minflt - minflt
            if len(cpu[FLOOR]) == 1:  # repetitions for about 2 * budget seconds
                rounds = math.ceil(2 * budget / max(wall["laptraj"][0] + wall[FLOOR][0], 1e-9))
                repeats = max(min_repeats, 5, min(max_repeats, rounds))
    finally:
        if enabled:
            gc.enable()
    timings = {name: Timing.of(values) for name, values in cpu.items()}
    notes = {
        "laptraj_wall_median": float(np.median(wall["laptraj"])),
        "floor_wall_median": float(np.median(wall[FLOOR])),
        "laptraj_page_faults_per_call": faults["laptraj"] / repeats,
        "floor_page_faults_per_call": faults[FLOOR] / repeats,
    }
    return timings, notes


def _add_row(section, mode, n, method, timings, errors, ref_name, memory, out_bytes):
    timing, base = timings[method], timings.get("laptraj")
    floor = timings.get(FLOOR)
    own = method in ("laptraj", PAIRED, FLOOR)
    # laptraj's floor ratio is the pair's (laptraj and the floor, CPU time, together).
    paired = method in ("laptraj", PAIRED) and floor is not None and PAIRED in timings
    error = errors.get("laptraj" if method == PAIRED else method)
    section.rows.append({
        "mode": mode,
        "n": n,
        "method": method,
        "time": timing.as_dict(),
        "peak_memory": memory,
        "memory_ratio": None if memory is None else memory / out_bytes,
        "floor_ratio": ratio(timings[PAIRED].median, floor.median) if paired else None,
        "rel_error": error,
        "speed_ratio": None if own else ratio(timing.median, base.median),
        "error_ratio": None if own or error is None else ratio(error, errors.get("laptraj")),
        "reference": ref_name if method != FLOOR else None,
    })


def _row(section: Section, mode: str, n: int, method: str = "laptraj") -> dict | None:
    for row in section.rows:
        if (row["mode"], row["n"], row["method"]) == (mode, n, method):
            return row
    return None


def _targets(section: Section, sizes, exponents, align) -> None:
    t = section.targets
    limits = {"hard": 0.06, "soft": 0.08, "hard scale": 0.4, "soft scale": 0.4}
    for mode in ("hard", "soft"):
        big = _row(section, mode, 1_000_000)
        t.append(check(f"{mode} n=1e6 time", big and big["time"]["median"], limits[mode],
                       unit="s", kind="time"))
        t.append(check(f"{mode} n=1e6 time / array-pass floor", big and big["floor_ratio"],
                       2.0, op="<=", kind="ratio"))
        t.append(check(f"{mode} n=1e6 peak memory / output", big and big["memory_ratio"],
                       3.0, kind="ratio"))
        for n in sizes:
            row = _row(section, mode, n)
            t.append(check(f"{mode} n={size_label(n)} rel. error", row and row["rel_error"],
                           1e-10, kind="sci"))
        if 1_000_000 not in sizes:
            t.append(check(f"{mode} n=1e6 rel. error", None, 1e-10, kind="sci"))
        exp_note = "" if max(sizes) >= 1_000_000 else f"fitted over n <= {max(sizes)}"
        t.append(check(f"{mode} scaling exponent", exponents.get(f"{mode} laptraj"), 1.15,
                       note=exp_note))
        naive = "naive eq14 NE" + (" w=1e9" if mode == "hard" else "")
        for n in sizes:
            row = _row(section, mode, n, naive)
            t.append(check(f"{mode} n={size_label(n)} faster than naive (t_naive/t_laptraj)",
                           row and row["speed_ratio"], 1.0, op=">", kind="ratio"))
    for mode in ("hard scale", "soft scale"):
        big = _row(section, mode, 1_000_000)
        t.append(check(f"{mode} weights n=1e6 time", big and big["time"]["median"],
                       limits[mode], unit="s", kind="time"))
        t.append(check(f"{mode} weights n=1e6 peak memory", big and big["peak_memory"],
                       200e6, kind="bytes"))
    for mode in ("hard", "soft"):
        big = _row(section, mode, 1_000_000, "laptraj reduced")
        t.append(check(f"{mode} n=1e6 reduction (scale-weight path) rel. error",
                       big and big["rel_error"], 1e-10, kind="sci"))
    t.append(check("align+laplace n=1000 d=3 in-process", align["direct"]["median"], 1e-3,
                   unit="s", kind="time"))
