"""The ``arap`` section: relaxed ARAP (eqs 17-23) against SVD-ARAP and least_squares.

Problem at every n: a LASA demonstration (``SHAPE``, demo ``DEMO``,
1000 samples, 2-D) resampled to n samples by a cubic spline over the
sample index; a compressing edit: the start held, the end moved
``END_PULL`` of the way toward the start, the sample at n/3 displaced by
``VIA_SHIFT`` of the demo's extent, perpendicular to the start-end line.
The start of every solver is the hard-constrained Laplacian result
(``laptraj.laplace``; no ``align``, so the compression stays in the
problem); the reference is the resampled demo; the three constrained
samples are fixed; ``mu = MU``.

Solvers: ``laptraj.arap`` with ``method`` relaxed, relaxed-fast and svd
(default iteration limits and tolerances), and
:func:`scipy.optimize.least_squares` (``method="trf"``, a banded
``jac_sparsity`` pattern, finite-difference Jacobian) on the residuals as
written in eqs 19-20 (``theta_i`` and ``sqrt(mu) * gamma_i`` with
``gamma_i = max(r_ref/r_mod, r_mod/r_ref) - 1``), with its default
tolerances and with ``ftol = xtol = gtol = 1e-15``. least_squares runs in
a child process that is stopped after ``peer_timeout`` seconds; sizes
above the first one that does not finish are skipped. Every result's cost
is the eq-21 cost computed by ``laptraj.arap_cost``; a solver is
"converged" when its cost is within 0.1% of the lowest cost any solver
reached from the same start.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing
import time
import warnings
from collections.abc import Sequence

import numpy as np

from benchmarks.common import (
    Column,
    Section,
    Timing,
    check,
    check_flag,
    ratio,
    size_label,
    time_call,
)

NAME = "arap"
TITLE = "arap: relaxed ARAP (eq 21) on a compressing edit of a LASA demo, d = 2, mu = 0.1"
SHAPE, DEMO = "GShape", 0
END_PULL = 0.3
VIA_SHIFT = 0.1
MU = 0.1
CONVERGED = 1e-3  # relative cost gap to the best solver
FULL_SIZES = (100, 1_000, 10_000)
RELAXED_ONLY_SIZES = (100_000, 1_000_000)
METHODS = ("relaxed", "relaxed-fast", "svd")
PEERS = (("least_squares default", {}),
         ("least_squares tol=1e-15", {"ftol": 1e-15, "xtol": 1e-15, "gtol": 1e-15}))

#: scipy.optimize.least_squares termination statuses.
LS_STATUS = {-1: "improper input", 0: "max_nfev reached", 1: "gtol met", 2: "ftol met",
             3: "xtol met", 4: "ftol and xtol met"}

COLUMNS = [
    Column.shared("n"),
    Column("solver", "solver"),
    Column.shared("time"),
    Column("iterations", "iter.", "int"),
    Column("cost", "eq-21 cost", "sci"),
    Column("cost_gap", "cost/best - 1", "sci"),
    Column("converged", "converged", "bool"),
    Column("cpu", "cpu (1st call)", "time"),
    Column("memory", "peak memory", "bytes"),
    Column("time_ratio", "t/t_relaxed", "ratio"),
    Column("cost_ratio", "cost/cost_relaxed", "ratio"),
    Column("status", "status"),
]


# ------------------------------------------------------------------ problem


def problem(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reference, start (Laplace result) and fixed indices of the edit at size n.

    Returns
    -------
    reference : ndarray, shape (n, 2)
    start : ndarray, shape (n, 2)
    fixed : ndarray of int, shape (3,)
    """
    from scipy.interpolate import CubicSpline

    import laptraj
    from tests.lasa import lasa_demo

    demo, _ = lasa_demo(SHAPE, DEMO)
    reference = CubicSpline(np.arange(len(demo)), demo)(np.linspace(0, len(demo) - 1, n))
    fixed = np.array([0, n // 3, n - 1])
    first, last = reference[0], reference[-1]
    chord = first - last
    normal = np.array([-chord[1], chord[0]]) / np.linalg.norm(chord)
    extent = float(np.max(np.ptp(reference, axis=0)))
    targets = np.array([first, reference[n // 3] + VIA_SHIFT * extent * normal,
                        last + END_PULL * chord])
    start = laptraj.laplace(reference, fixed, targets)
    return reference, start, fixed


# ------------------------------------------------------- the least_squares peer


def _angles(points: np.ndarray) -> np.ndarray:
    a = points[1:-1] - points[:-2]
    b = points[2:] - points[1:-1]
    if points.shape[1] == 2:
        wedge = np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])
    else:
        i, j = np.triu_indices(points.shape[1], 1)
        wedge = np.sqrt(np.sum((a[:, i] * b[:, j] - a[:, j] * b[:, i]) ** 2, axis=1))
    return np.arctan2(wedge, np.einsum("ij,ij->i", a, b))


def _ratios(points: np.ndarray) -> np.ndarray:
    lengths = np.linalg.norm(np.diff(points, axis=0), axis=1)
    return lengths[1:] / lengths[:-1]


def eq20_residuals(points: np.ndarray, ref_angles, ref_ratios, sqrt_mu) -> np.ndarray:
    """``theta_i`` (eq 19) and ``sqrt(mu) gamma_i`` (eq 20, as written), shape (2 (n-2),)."""
    theta = ref_angles - _angles(points)
    r = _ratios(points)
    gamma = np.maximum(ref_ratios / r, r / ref_ratios) - 1.0
    return np.concatenate([theta, sqrt_mu * gamma])


def jacobian_pattern(n: int, d: int, free: np.ndarray):
    """Sparsity of the residuals' Jacobian: term i touches samples i-1, i, i+1."""
    import scipy.sparse as sp

    column = np.full(n, -1)
    column[free] = np.arange(free.size)
    rows, cols = [], []
    terms = np.arange(n - 2)
    for block in (0, 1):
        for offset in (0, 1, 2):
            sample = terms + offset
            ok = column[sample] >= 0
            for k in range(d):
                rows.append(block * (n - 2) + terms[ok])
                cols.append(column[sample[ok]] * d + k)
    r, c = np.concatenate(rows), np.concatenate(cols)
    return sp.csr_matrix((np.ones(r.size), (r, c)), shape=(2 * (n - 2), free.size * d))


def least_squares_solve(start, reference, fixed, mu=MU, **tolerances):
    """Minimize eq 21 with scipy's least_squares (trf) on the residuals as written.

    Returns
    -------
    points : ndarray, shape (n, d)
    nfev : int
        Residual evaluations (each finite-difference Jacobian costs a few).
    status : int
        least_squares' termination status.
    """
    from scipy.optimize import least_squares

    n, d = start.shape
    free = np.setdiff1d(np.arange(n), fixed)
    ref_angles, ref_ratios = _angles(reference), _ratios(reference)
    sqrt_mu = math.sqrt(mu)

    def fun(x):
        points = start.copy()
        points[free] = x.reshape(-1, d)
        return eq20_residuals(points, ref_angles, ref_ratios, sqrt_mu)

    result = least_squares(fun, start[free].ravel(), method="trf",
                           jac_sparsity=jacobian_pattern(n, d, free), **tolerances)
    out = start.copy()
    out[free] = result.x.reshape(-1, d)
    return out, int(result.nfev), int(result.status)


def _peer_child(conn, n, tolerances):
    """Child process: build the problem, then one timed least_squares run per request."""
    from laptraj.solvers.arap import arap_cost

    with contextlib.suppress(BrokenPipeError, EOFError):
        reference, start, fixed = problem(n)
        conn.send(("ready",))
        while conn.recv() == "run":
            began = time.perf_counter()
            points, nfev, status = least_squares_solve(start, reference, fixed, **tolerances)
            elapsed = time.perf_counter() - began
            conn.send(("done", elapsed, arap_cost(points, reference, MU), nfev, status))


def run_peer(n: int, tolerances: dict, repeats: int, timeout: float) -> dict:
    """least_squares at size n in a child process; a run not finished in ``timeout`` s is stopped.

    Repetitions stop early when one run takes more than a third of the
    timeout. Returns ``{"times": [...], "cost":, "nfev":, "status":}``,
    ``{"timeout": seconds}`` or ``{"error": text}``.
    """
    context = multiprocessing.get_context("fork")
    parent, child = context.Pipe()
    process = context.Process(target=_peer_child, args=(child, n, tolerances), daemon=True)
    process.start()
    child.close()
    outcome: dict = {"error": "least_squares child exited without a result"}
    times: list[float] = []
    try:
        if not parent.poll(120.0) or parent.recv()[0] != "ready":
            return {"error": "least_squares child did not start"}
        while len(times) < repeats:
            parent.send("run")
            if not parent.poll(timeout):
                outcome = {"timeout": timeout}
                return outcome
            _, elapsed, cost, nfev, status = parent.recv()
            times.append(elapsed)
            outcome = {"times": times, "cost": cost, "nfev": nfev, "status": status}
            if elapsed > timeout / 3:
                break
        parent.send("stop")
    except (EOFError, BrokenPipeError):
        pass
    finally:
        process.join(timeout=0.0 if "timeout" in outcome else 5.0)
        if process.is_alive():
            process.terminate()
            process.join()
        parent.close()
    return outcome


# -------------------------------------------------------------------- ours


def solve_with_report(start, reference, fixed, method: str):
    """``laptraj.arap`` once, untimed; returns the result, its iteration count, and warnings."""
    from laptraj.solvers.arap import arap

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result, report = arap(start, reference, fixed, method=method, mu=MU, full_output=True)
    return result, report.iterations, [str(w.message) for w in caught]


def _ours(n, reference, start, fixed, method, budget, min_repeats, cap,
          memory: bool = False) -> dict:
    from benchmarks.common import peak_memory
    from laptraj.solvers.arap import arap, arap_cost

    began, cpu = time.perf_counter(), time.process_time()
    result, count, messages = solve_with_report(start, reference, fixed, method)
    first, cpu = time.perf_counter() - began, time.process_time() - cpu
    warned = any("did not converge" in m for m in messages)

    def solve():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            arap(start, reference, fixed, method=method, mu=MU)

    if first > cap:  # too slow to repeat: the first call is the one sample
        timing = Timing.of([first])
    else:
        timing = time_call(solve, budget=budget, min_repeats=min_repeats, warmup=False,
                           cap=cap)
    return {
        "n": n,
        "solver": method,
        "time": timing.as_dict(),
        "iterations": count,
        "cost": arap_cost(result, reference, MU),
        "status": "hit max_iterations" if warned else "ok",
        "cpu": cpu,
        "memory": peak_memory(lambda: solve_with_report(start, reference, fixed, method))
        if memory else None,
    }


def run(sizes: Sequence[int] = FULL_SIZES, *,
        relaxed_only_sizes: Sequence[int] = RELAXED_ONLY_SIZES,
        peer_sizes: Sequence[int] | None = None, budget: float = 2.0, min_repeats: int = 3,
        peer_timeout: float = 60.0, peer_repeats: int = 3, cap: float = 20.0) -> Section:
    """Run the section (see the module docstring for the problem and solvers).

    ``peer_sizes`` (default: ``sizes``) are the sizes least_squares is tried at.
    laptraj's solvers repeat fewer than ``min_repeats`` times when that would
    take more than ``cap`` seconds (a call slower than ``cap`` is timed once).
    """
    peer_sizes = sizes if peer_sizes is None else peer_sizes
    from laptraj.solvers.arap import arap_cost  # ImportError: section not available

    section = Section(NAME, TITLE, columns=COLUMNS)
    all_sizes = sorted({*sizes, *relaxed_only_sizes})
    for n in all_sizes:
        reference, start, fixed = problem(n)
        methods = METHODS if n in sizes else ("relaxed",)
        rows = [_ours(n, reference, start, fixed, m, budget, min_repeats, cap,
                      memory=n not in sizes) for m in methods]
        start_cost = arap_cost(start, reference, MU)
        rows.insert(0, {"n": n, "solver": "start (laplace)", "time": None, "iterations": None,
                        "cost": start_cost, "status": ""})
        if n in peer_sizes:
            for label, tolerances in PEERS:
                rows.append(_peer_row(n, label, tolerances, peer_repeats, peer_timeout))
        best = min(r["cost"] for r in rows if r["cost"] is not None)
        relaxed = next(r for r in rows if r["solver"] == "relaxed")
        for row in rows:
            cost = row["cost"]
            row["cost_gap"] = None if cost is None else (cost / best - 1.0 if best > 0 else 0.0)
            row["converged"] = None if cost is None or row["time"] is None else bool(
                cost <= best * (1 + CONVERGED))
            median = row["time"]["median"] if row["time"] else None
            row["time_ratio"] = (None if row is relaxed
                                 else ratio(median, relaxed["time"]["median"]))
            row["cost_ratio"] = None if row is relaxed else ratio(cost, relaxed["cost"])
        section.rows += rows
    _targets(section)
    section.notes += [
        f"Problem: LASA {SHAPE} demo {DEMO} resampled to n (cubic spline over the index); start "
        f"held, end moved {END_PULL:g} of the way to the start, sample n/3 moved "
        f"{VIA_SHIFT:g} x extent sideways; start = laplace (hard), reference = the demo.",
        "least_squares: trf, banded jac_sparsity (finite differences), residuals theta_i and "
        "sqrt(mu)*(max(r_ref/r_mod, r_mod/r_ref) - 1) as written in eqs 19-20; run in a child "
        f"process, stopped after {peer_timeout:g} s per run (then reported as not finished).",
        "converged = eq-21 cost within 0.1% of the lowest cost any solver reached from the "
        "same start; 'svd' minimizes the classic ARAP energy, not eq 21 (a baseline).",
        "iter.: relaxed = linear solves (accepted or rejected LM steps), relaxed-fast = sweeps, "
        "svd = local/global rounds; least_squares: residual evaluations (nfev).",
        "cpu (1st call): process time of the first, untimed call (all threads; on a shared "
        "machine closer to the unloaded wall time than the wall time is); peak memory: "
        "tracemalloc's peak during one more call (sizes where only relaxed runs).",
    ]
    return section


def _peer_row(n, label, tolerances, repeats, timeout) -> dict:
    """Run one least_squares variant at size n."""
    row = {"n": n, "solver": label, "time": None, "iterations": None, "cost": None}
    outcome = run_peer(n, tolerances, repeats, timeout)
    if "times" in outcome:
        row.update(time=Timing.of(outcome["times"]).as_dict(), iterations=outcome["nfev"],
                   cost=outcome["cost"],
                   status=f"{outcome['status']}: {LS_STATUS.get(outcome['status'], '?')}")
    elif "timeout" in outcome:
        row["status"] = f"stopped: not finished in {timeout:g} s"
    else:
        row["status"] = outcome["error"]
    return row


def _find(section, n, solver):
    for row in section.rows:
        if row["n"] == n and row["solver"] == solver:
            return row
    return None


def _targets(section: Section) -> None:
    t = section.targets
    for n, limit in ((1_000, 0.020), (10_000, 0.3), (100_000, 1.0), (1_000_000, 15.0)):
        row = _find(section, n, "relaxed")
        t.append(check(f"relaxed n={size_label(n)} time", row and row["time"]["median"], limit,
                       kind="time"))
        t.append(check_flag(f"relaxed n={size_label(n)} converged", row and row["converged"]))
    small, large = _find(section, 100_000, "relaxed"), _find(section, 1_000_000, "relaxed")
    if small and large and small["memory"] and large["memory"]:
        t.append(check("relaxed peak memory n=1e6 / n=1e5 (O(n): about 10)",
                       large["memory"] / small["memory"], 11.0, kind="ratio"))
    relaxed = _find(section, 1_000, "relaxed")
    for label, _ in PEERS:
        peer = _find(section, 1_000, label)
        finished = peer is not None and peer["time"] is not None
        t.append(check(f"relaxed n=1000 faster than {label} (t_peer/t_relaxed)",
                       peer["time_ratio"] if finished and relaxed else None, 1.0,
                       op=">", kind="ratio"))
        t.append(check_flag(f"relaxed n=1000 cost <= {label} cost",
                            bool(relaxed["cost"] <= peer["cost"]) if finished and relaxed
                            else None))
    for n in sorted({r["n"] for r in section.rows}):
        fast, exact = _find(section, n, "relaxed-fast"), _find(section, n, "relaxed")
        if fast is None:
            continue
        t.append(check(f"relaxed-fast n={size_label(n)} no slower than relaxed (t_fast/t_relaxed)",
                       fast["time_ratio"], 1.0, op="<=", kind="ratio",
                       note=f"cost gap to relaxed {fast['cost'] / exact['cost'] - 1:+.2e}"))
