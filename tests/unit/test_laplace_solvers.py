"""The Laplacian solvers: closed form, banded augmented solve, LaplaceSystem.

Checked against the exact rational reference of ``tests/exact.py`` (its own
parametrisation, exact arithmetic) and against each other.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from laptraj import InputError, LaplaceSystem, SolverError, laplace
from laptraj.solvers import laplace as laplace_module
from laptraj.solvers.banded import REFINE_FROM
from laptraj.solvers.laplace import DENSE_KNOTS, ClosedForm
from tests.exact import exact_laplace
from tests.oracles import dense_laplace


def random_walk(n, d, seed):
    return np.cumsum(np.random.default_rng(seed).normal(size=(n, d)), axis=0)


def relative(result, exact, points):
    """max |P' - P'_exact| relative to the edit's size max |P'_exact - P|."""
    return np.abs(result - exact).max() / max(np.abs(exact - points).max(), 1e-300)


@st.composite
def problems(draw):
    n = draw(st.integers(3, 40))
    d = draw(st.integers(1, 3))
    ends = draw(st.sampled_from(["keep", "free"]))
    # Constraint sets with neighbours, ends and singletons: a random subset
    # plus optional extras.
    pool = draw(st.sets(st.integers(0, n - 1), min_size=1, max_size=n))
    if draw(st.booleans()):
        pool |= {0, n - 1}
    first = min(pool)
    if draw(st.booleans()) and first + 1 < n:
        pool.add(first + 1)  # two samples 1 apart
    if ends == "free" and len(pool) < 2:
        pool.add(n - 1 if first != n - 1 else 0)
    indices = np.array(sorted(pool))
    rng = np.random.default_rng(draw(st.integers(0, 2**16)))
    rng.shuffle(indices)
    hard = draw(st.booleans())
    omega = draw(st.sampled_from([0.3, 1.0, 10.0, 1e4, 1e9]))
    weights = rng.uniform(0.5, 2.0, size=len(indices))
    points = rng.normal(size=(n, d)).cumsum(axis=0)
    targets = points[indices] + rng.normal(size=(len(indices), d))
    return points, indices, targets, dict(hard=hard, omega=omega, ends=ends,
                                          constraint_weights=weights)


@settings(max_examples=60, deadline=None, derandomize=True, database=None)
@given(problems())
def test_closed_form_and_banded_match_the_exact_optimum(problem):
    points, indices, targets, options = problem
    _, exact = exact_laplace(points, indices, targets, **options)
    closed = LaplaceSystem(points, indices, **options, method="closed")
    assert closed.path == "closed form"
    banded = LaplaceSystem(points, indices, **options, method="banded")
    assert banded.path == "banded"
    assert relative(closed.solve(targets), exact, points) < 1e-12
    assert relative(banded.solve(targets), exact, points) < 1e-10
    # The one-shot function takes the closed form too.
    assert relative(laplace(points, indices, targets, **options), exact, points) < 1e-12


@pytest.mark.parametrize("ends", ["keep", "free"])
@pytest.mark.parametrize("hard", [True, False])
@pytest.mark.parametrize("case", ["neighbours", "both ends", "single", "dense block"])
def test_hard_cases_at_larger_n(case, hard, ends):
    n = 3000
    points = random_walk(n, 3, 4) * 0.05
    indices = {
        "neighbours": [10, 11, 1500, 1501, 2990],
        "both ends": [0, 1, n - 2, n - 1],
        "single": [1234],
        "dense block": list(range(700, 720)) + [2500],
    }[case]
    if ends == "free" and len(indices) < 2:
        indices = [1234, 2000]
    indices = np.array(indices)
    rng = np.random.default_rng(len(indices))
    targets = points[indices] + rng.uniform(-2, 2, size=(len(indices), 3))
    options = dict(hard=hard, omega=50.0, ends=ends)
    samples = np.unique(np.concatenate([np.arange(0, n, 7), indices, np.clip(indices + 1, 0, n - 1),
                                        np.clip(indices - 1, 0, n - 1), [n - 1]]))
    _, exact = exact_laplace(points, indices, targets, samples=samples, **options)
    system = LaplaceSystem(points, indices, **options)
    assert system.path == "closed form"
    result = system.solve(targets)
    scale = np.abs(exact - points[samples]).max()
    assert np.abs(result[samples] - exact).max() / scale < 1e-12
    banded = LaplaceSystem(points, indices, **options, method="banded").solve(targets)
    assert relative(result, banded, points) < 1e-9


@pytest.mark.parametrize("ends", ["keep", "free"])
@pytest.mark.parametrize("hard", [True, False])
def test_half_the_samples_constrained(hard, ends):
    # k = n / 2 knots (every other sample): the knot system is as large as
    # the banded one; above DENSE_KNOTS it is solved banded.
    n = 2 * (DENSE_KNOTS + 6)
    points = random_walk(n, 2, 8)
    indices = np.arange(0, n, 2)
    targets = points[indices] + np.random.default_rng(1).normal(size=(len(indices), 2))
    options = dict(hard=hard, omega=3.0, ends=ends)
    if hard:
        _, exact = exact_laplace(points, indices, targets, **options)
    else:  # the exact soft reference costs seconds at this k; dense SVD is accurate here
        exact = dense_laplace(points, indices, targets, **options)
    result = LaplaceSystem(points, indices, **options, method="closed").solve(targets)
    assert relative(result, exact, points) < (1e-12 if hard else 1e-11)


def test_soft_rows_tend_to_hard_ones_and_match_dense_weights():
    points = random_walk(200, 2, 3)
    indices = np.array([0, 60, 61, 199])
    targets = points[indices] + [[1.0, 0.0], [0.0, 2.0], [1.0, 1.0], [-1.0, 0.5]]
    hard = laplace(points, indices, targets)
    gaps = [np.abs(laplace(points, indices, targets, hard=False, omega=w) - hard).max()
            for w in (1.0, 1e2, 1e4, 1e6)]
    assert all(b < 1e-3 * a for a, b in zip(gaps, gaps[1:], strict=False))
    w = np.array([1.0, 5.0, 0.2, 2.0])
    ours = laplace(points, indices, targets, hard=False, omega=2.0, constraint_weights=w)
    ref = dense_laplace(points, indices, targets, hard=False, omega=2.0, weights=w)
    assert relative(ours, ref, points) < 1e-12


@pytest.mark.parametrize("omega", [1e-99, 1e-8, 1e99])
def test_extreme_soft_weights_stay_exact(omega):
    # Very weak soft rows would make the closed form's knot system lose its
    # translation mode: the banded solve takes over.
    points = random_walk(50, 2, 1)
    indices = np.array([0, 1, 16, 23, 49])
    targets = points[indices] + np.random.default_rng(2).normal(size=(5, 2))
    for ends in ("keep", "free"):
        _, exact = exact_laplace(points, indices, targets, hard=False, omega=omega, ends=ends)
        system = LaplaceSystem(points, indices, hard=False, omega=omega, ends=ends)
        assert system.path == ("closed form" if omega > 1 else "banded")
        assert relative(system.solve(targets), exact, points) < 1e-12
    with pytest.raises(SolverError, match="too ill-conditioned"):
        if omega < 1:
            LaplaceSystem(points, indices, hard=False, omega=omega, method="closed")
        else:
            raise SolverError("too ill-conditioned (not expected to be refused)")


@pytest.mark.parametrize("hard", [True, False])
def test_refinement_step_keeps_or_improves_accuracy(hard):
    # Refinement starts at REFINE_FROM unknowns (n = 200,000); forced at small n.
    assert REFINE_FROM == 400_000
    n = 6000
    points = random_walk(n, 3, 5) * 0.01
    indices = np.array([0, 2500, n - 1])
    targets = points[indices] + [[1.0, 2.0, 3.0], [-2.0, 1.0, 0.5], [3.0, 3.0, -1.0]]
    options = dict(hard=hard, omega=30.0)
    _, exact = exact_laplace(points, indices, targets, **options)
    plain = LaplaceSystem(points, indices, **options, method="banded")
    refined = LaplaceSystem(points, indices, **options, method="banded", refine_from=0)
    assert (plain.path, refined.path) == ("banded", "banded + refinement")
    e_plain = relative(plain.solve(targets), exact, points)
    e_refined = relative(refined.solve(targets), exact, points)
    assert e_refined < 1e-13
    assert e_refined <= e_plain


@pytest.mark.parametrize("hard", [True, False])
@pytest.mark.parametrize("ends", ["keep", "free"])
def test_refinement_with_scale_weights_matches_dense(hard, ends):
    points = random_walk(300, 2, 6)
    points[100] = points[101]  # a duplicate sample
    indices = np.array([0, 40, 41, 299])
    targets = points[indices] + np.random.default_rng(4).normal(size=(4, 2))
    w = np.array([1.0, 2.0, 0.5, 1.0])
    options = dict(hard=hard, omega=5.0, ends=ends, weights="scale", constraint_weights=w)
    from laptraj import laplacian_matrix

    ref = dense_laplace(points, indices, targets, hard=hard, omega=5.0, ends=ends, weights=w,
                        laplacian=laplacian_matrix(points, "scale").toarray())
    refined = LaplaceSystem(points, indices, **options, method="banded", refine_from=0)
    assert refined.path == "banded + refinement"
    assert relative(refined.solve(targets), ref, points) < 1e-10
    auto = LaplaceSystem(points, indices, **options)
    # The duplicate sample's weight (1 / (1e-9 of the path)) makes the reduced
    # knot system ill conditioned: the augmented solve takes over (ends free:
    # always the augmented solve).
    assert auto.path == "banded"
    assert relative(auto.solve(targets), ref, points) < 1e-10


@settings(max_examples=40, deadline=None)
@given(problems())
def test_reduced_solve_matches_dense_with_scale_weights(problem):
    # Constraint sets with neighbours, ends and singletons, hard and soft.
    from laptraj import laplacian_matrix

    points, indices, targets, options = problem
    n = len(points)
    if options["ends"] == "free" or n - len(indices) < 3:
        return
    options = {**options, "weights": "scale"}
    if options["hard"] or options["omega"] <= 1e4:
        ref = dense_laplace(points, indices, targets, hard=options["hard"],
                            omega=options["omega"], weights=options["constraint_weights"],
                            laplacian=laplacian_matrix(points, "scale").toarray())
    else:  # the dense solve of rows weighted 1e9 is itself only good to about 1e-7
        ref = LaplaceSystem(points, indices, **options, method="banded",
                            refine_from=0).solve(targets)
    try:
        system = LaplaceSystem(points, indices, **options, method="reduced")
    except SolverError:  # soft weights too weak, or an ill-conditioned knot system
        assert LaplaceSystem(points, indices, **options).path.startswith("banded")
        return
    assert system.path == "reduced + refinement" and system.unknowns == len(indices)
    assert relative(system.solve(targets), ref, points) < 1e-10


@pytest.mark.parametrize("hard", [True, False])
@pytest.mark.parametrize("knots", ["three", "neighbours", "single", "half"])
def test_reduced_solve_matches_the_exact_optimum(hard, knots):
    # Uniform weights have an exact rational reference; the reduction does not
    # use their structure, so it is checked there (n = 3000, stretches up to 1500;
    # every other sample constrained at n = 60, the exact knot system being dense).
    n = 60 if knots == "half" else 3000
    points = random_walk(n, 3, 12) * 0.01
    indices = {"three": np.array([0, n // 2, n - 1]), "neighbours": np.array([10, 11, 2000]),
               "single": np.array([1200]), "half": np.arange(0, n, 2)}[knots]
    rng = np.random.default_rng(5)
    targets = points[indices] + rng.normal(size=(len(indices), 3))
    options = dict(hard=hard, omega=30.0)
    _, exact = exact_laplace(points, indices, targets, **options)
    system = LaplaceSystem(points, indices, **options, method="reduced", response=False)
    assert system.path == "reduced + refinement"
    assert relative(system.solve(targets), exact, points) < 1e-12


@pytest.mark.parametrize("ends_free", [False, True], ids=["knots at both ends", "free ends"])
def test_grounded_pivots_match_dense_elimination(ends_free, monkeypatch):
    # The resistance form of the pivots against Gaussian elimination of the dense
    # matrix K (every stretch long enough to get them), with scale-like weights.
    from laptraj.solvers import banded

    monkeypatch.setattr(banded, "GROUNDED_FROM", 2)
    rng = np.random.default_rng(8)
    n = 40
    edges = 1.0 / rng.uniform(0.2, 3.0, n - 1)
    fixed = np.zeros(n, dtype=bool)
    fixed[[7, 8, 25] if ends_free else [0, 7, 8, 25, n - 1]] = True
    joined = ~(fixed[1:] | fixed[:-1])
    diag = np.zeros(n)
    diag[:-1] += edges
    diag[1:] += edges
    diag[fixed] = 1.0
    off = np.where(joined, -edges, 0.0)
    dk, ek = np.ones(n), np.zeros(n - 1)
    banded.grounded_pivots(dk, ek, edges, fixed)
    K = np.diag(diag) + np.diag(off, 1) + np.diag(off, -1)
    pivots = np.empty(n)  # elimination without pivoting, one row at a time
    work = K.copy()
    for i in range(n):
        pivots[i] = work[i, i]
        if i + 1 < n:
            work[i + 1, i + 1] -= work[i + 1, i] * work[i, i + 1] / work[i, i]
    free = ~fixed
    np.testing.assert_allclose(dk[free], pivots[free], rtol=1e-13)
    np.testing.assert_allclose(ek[joined], off[joined] / pivots[:-1][joined], rtol=1e-13)
    # The factors solve K: L D L^T = K on the free samples.
    L = np.eye(n) + np.diag(np.where(joined, ek, 0.0), -1)
    dense = L @ np.diag(np.where(free, dk, 1.0)) @ L.T
    np.testing.assert_allclose(dense[np.ix_(free, free)], K[np.ix_(free, free)], atol=1e-13)


def test_reduced_solve_is_exact_without_refinement_on_long_stretches():
    # Stretches of 5e4 samples: with dpttrf's pivots the plain reduced solve is off
    # by 1.5e-10 of the edit (measured), with the grounded pivots by 1.4e-12.
    n = 100_000
    points = random_walk(n, 3, 4) * 0.003
    indices = np.array([0, n // 2, n - 1])
    targets = points[indices] + np.array([[0.5, -1.0, 0.2], [1.0, 0.3, -0.4], [-0.2, 0.8, 1.1]])
    samples = np.unique(np.concatenate([np.arange(0, n, 997), [1, n // 2 + 1, n - 2]]))
    for options in (dict(hard=True), dict(hard=False, omega=30.0)):
        _, exact = exact_laplace(points, indices, targets, samples=samples, **options)
        system = LaplaceSystem(points, indices, **options, method="reduced", response=False)
        system._banded.steps = 0
        result = system.solve(targets)
        assert relative(result[samples], exact, points[samples]) < 1e-11
    # Short stretches (dpttrf's pivots) beside a long one (grounded pivots).
    n = 12_000
    indices = np.array([3, 9, 11_000])
    points = points[:n]
    targets = points[indices] + np.array([[0.5, -1.0, 0.2], [1.0, 0.3, -0.4], [-0.2, 0.8, 1.1]])
    _, exact = exact_laplace(points, indices, targets, samples=np.arange(0, n, 7))
    system = LaplaceSystem(points, indices, method="reduced", response=False)
    system._banded.steps = 0
    assert relative(system.solve(targets)[::7], exact, points[::7]) < 1e-12


def test_reduced_solve_falls_back_where_it_is_not_accurate():
    points = random_walk(200, 2, 3)
    indices = np.array([0, 100, 199])
    targets = points[indices] + 1.0
    # Soft weights so weak that only they fix the translation mode.
    weak = dict(hard=False, omega=1e-9, weights="scale")
    assert LaplaceSystem(points, indices, **weak).path == "banded"
    with pytest.raises(SolverError, match="too ill-conditioned"):
        LaplaceSystem(points, indices, **weak, method="reduced")
    with pytest.raises(InputError, match="ends 'keep'"):
        LaplaceSystem(points, indices, weights="scale", ends="free", method="reduced")
    from laptraj import laplacian_matrix

    ref = dense_laplace(points, indices, targets, hard=False, omega=1e-9,
                        laplacian=laplacian_matrix(points, "scale").toarray())
    # The dense least-squares solve of rows weighted 1e-9 is itself good to about 1e-8.
    assert relative(laplace(points, indices, targets, **weak), ref, points) < 1e-7


def test_solve_many_matches_one_shot_calls():
    points = random_walk(1000, 2, 9)
    indices = np.array([999, 0, 500])  # any order
    rng = np.random.default_rng(3)
    for options in (dict(), dict(hard=False, omega=7.0), dict(ends="free"),
                    dict(weights="scale"), dict(weights="scale", hard=False)):
        system = LaplaceSystem(points, indices, **options)
        structured = LaplaceSystem(points, indices, **options, response=False)
        for _ in range(3):
            targets = points[indices] + rng.normal(size=(3, 2))
            once = laplace(points, indices, targets, **options)
            many = system.solve(targets)
            np.testing.assert_allclose(many, once, rtol=0, atol=1e-12)
            np.testing.assert_allclose(structured.solve(targets), once, rtol=0, atol=1e-12)
            if options.get("hard", True):
                np.testing.assert_array_equal(many[indices], targets)
        expected = "closed form" if options.get("weights") != "scale" else "reduced + refinement"
        assert system.path == expected
    assert system.response is None and LaplaceSystem(points, indices).response.shape == (1000, 3)


def test_displacement_is_the_same_for_an_aligned_copy():
    # The system depends on the reference only through its Laplacian, which a
    # similarity leaves unchanged: displacement() serves aligned copies.
    points = random_walk(400, 2, 2)
    indices = np.array([0, 200, 399])
    shifts = np.random.default_rng(0).normal(size=(3, 2))
    c, s = np.cos(0.7), np.sin(0.7)
    moved = 1.7 * points @ np.array([[c, -s], [s, c]]) + [3.0, -1.0]
    for weights in ("uniform", "scale"):
        a = LaplaceSystem(points, indices, weights=weights).displacement(shifts)
        b = laplace(moved, indices, moved[indices] + shifts, weights=weights) - moved
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-10)


@pytest.mark.parametrize("block", [1 << 16, 7, 1])
def test_objective_matches_a_dense_evaluation(block, monkeypatch):
    import laptraj.solvers.laplace as module

    monkeypatch.setattr(module, "FIGURE_ROWS", block)  # evaluated in blocks of this many rows
    points = random_walk(60, 2, 1)
    indices = np.array([0, 30, 59])
    targets = points[indices] + 1.0
    w = np.array([1.0, 2.0, 3.0])
    for hard, ends in ((True, "keep"), (False, "keep"), (False, "free")):
        system = LaplaceSystem(points, indices, hard=hard, omega=4.0, ends=ends,
                               constraint_weights=w)
        result = system.solve(targets)
        L = np.eye(60) - 0.5 * (np.eye(60, k=1) + np.eye(60, k=-1))
        L[0, 1] = L[-1, -2] = -1.0
        rows = slice(None) if ends == "keep" else slice(1, -1)
        expected = np.sum((L @ (result - points))[rows] ** 2)
        if not hard:
            expected += np.sum(((4.0 * w)[:, None] * (result[indices] - targets)) ** 2)
        assert system.objective(result, targets) == pytest.approx(expected, rel=1e-12)


def test_bad_options_and_targets():
    points = random_walk(20, 2, 0)
    with pytest.raises(InputError, match="closed form needs uniform weights"):
        LaplaceSystem(points, [0, 19], weights="scale", method="closed")
    with pytest.raises(InputError, match="`method` must be one of"):
        LaplaceSystem(points, [0, 19], method="qr")
    system = LaplaceSystem(points, [0, 19])
    with pytest.raises(InputError, match=r"Expected targets with shape \(2, 2\)"):
        system.solve(np.zeros((3, 2)))
    with pytest.raises(InputError, match="targets contain non-finite values"):
        system.solve([[0.0, 0.0], [np.nan, 1.0]])


def test_two_samples_use_the_banded_solve():
    points = np.array([[0.0], [1.0]])
    system = LaplaceSystem(points, [1])
    assert system.path == "banded"
    np.testing.assert_allclose(system.solve([[3.0]]), [[2.0], [3.0]])


TINY_CASES = [
    (3, [1]), (3, [0, 2]), (7, [0, 1, 2, 3, 4, 5, 6]), (40, [5, 6, 30]), (40, [0, 39]),
    (1000, [17]), (1000, [0, 1, 500, 998, 999]), (20_000, [3, 90, 91, 5000, 12000, 15000,
                                                         19990, 19999]),
]


@pytest.mark.parametrize(("n", "knots", "ends"), [
    (n, knots, ends) for ends in ("keep", "free") for n, knots in TINY_CASES
    if ends == "keep" or len(knots) >= 2  # ends 'free' needs two constraints
], ids=lambda v: str(v)[:12])
def test_tiny_closed_form_matches_the_numpy_one_and_the_exact_optimum(n, knots, ends):
    # The Python-number set-up of a few hard knots against the numpy closed form
    # (explicit inverse of the knot system, numpy cubics) and the exact reference.
    from laptraj.solvers.laplace import TINY_KNOTS, TinyClosedForm, closed_form

    knots = np.array(knots)
    assert len(knots) <= TINY_KNOTS and isinstance(closed_form(n, knots, None, ends),
                                                   TinyClosedForm)
    rng = np.random.default_rng(n + len(knots))
    points = random_walk(n, 3, n) * 0.01
    shifts = rng.normal(size=(len(knots), 3))
    tiny = TinyClosedForm(n, knots, ends).displacement(shifts, base=points)
    numpy_form = ClosedForm(n, knots, None, ends).displacement(shifts, base=points)
    edit = np.abs(numpy_form - points).max()
    assert edit > 0.1
    assert np.abs(tiny - numpy_form).max() <= 1e-13 * edit
    if n <= 1000:
        samples, exact = exact_laplace(points, knots, points[knots] + shifts, ends=ends,
                                       samples=np.unique(np.r_[0:n:7, knots, n - 1]))
        assert relative(tiny[samples], exact, points[samples]) < 1e-13


@pytest.mark.parametrize(("n", "knots", "ends"), [
    (n, knots, ends) for ends in ("keep", "free") for n, knots in TINY_CASES
    if ends == "keep" or len(knots) >= 2
], ids=lambda v: str(v)[:12])
def test_tiny_soft_closed_form_matches_the_numpy_one_and_the_exact_optimum(n, knots, ends):
    # The Python-number assembly of a few soft knots' system against the numpy
    # closed form's (the same equilibrated matrix) and the exact reference.
    from laptraj.solvers.laplace import TINY_KNOTS, TinySoftClosedForm, closed_form

    knots = np.array(knots)
    rng = np.random.default_rng(n + 7 * len(knots))
    penalties = 10.0 ** rng.uniform(0.0, 2.0, size=len(knots))
    assert len(knots) <= TINY_KNOTS and isinstance(
        closed_form(n, knots, penalties, ends), TinySoftClosedForm)
    points = random_walk(n, 3, n) * 0.01
    shifts = rng.normal(size=(len(knots), 3))
    tiny = TinySoftClosedForm(n, knots, penalties, ends).displacement(shifts, base=points)
    numpy_form = ClosedForm(n, knots, penalties, ends).displacement(shifts, base=points)
    edit = np.abs(numpy_form - points).max()
    assert edit > 0.01
    assert np.abs(tiny - numpy_form).max() <= 1e-13 * edit
    if n <= 1000:
        omega = 1.0  # the penalties are omega times the weights
        samples, exact = exact_laplace(points, knots, points[knots] + shifts, ends=ends,
                                       hard=False, omega=omega, constraint_weights=penalties,
                                       samples=np.unique(np.r_[0:n:7, knots, n - 1]))
        assert relative(tiny[samples], exact, points[samples]) < 1e-12


def test_closed_form_knot_system_is_diagonally_dominant():
    # The hard knot system (moment equations) is symmetric and strictly
    # diagonally dominant for any gaps: no pivoting needed, well conditioned.
    knots = np.array([0, 1, 2, 50, 51, 4000, 9999])
    system = ClosedForm(10_000, knots)
    T = system.dense
    assert np.allclose(T, T.T)
    off = np.abs(T).sum(axis=1) - np.abs(np.diag(T))
    assert np.all(np.abs(np.diag(T)) > 1.5 * off)
    scale = 1.0 / np.sqrt(np.diag(T))
    assert np.linalg.cond(scale[:, None] * T * scale) < 3.0


def test_finiteness_checks_survive_sums_that_overflow():
    # Input and output are checked through one sum each (the output's added up
    # block by block during the evaluation): a sum that overflows on finite
    # values must not be taken for a non-finite value.
    points = np.full((60, 2), 1e307)
    indices = np.array([0, 59])
    result = laplace(points, indices, points[indices] + 1e306)
    assert np.isfinite(result).all()
    np.testing.assert_allclose(result, points + 1e306, rtol=1e-15)
    # A genuinely non-finite result is still refused.
    far = np.full((60, 2), -1.7e308)
    with pytest.raises(SolverError, match="non-finite values"):
        laplace(far, indices, np.full((2, 2), 1.7e308))


@pytest.mark.parametrize(("block", "runs", "products"),
                         [(16, 8, 65536), (16, 1, 65536), (64, 0, 65536), (4, 8, 65536),
                          (256, 8, 65536), (64, 8, 100), (64, 8, 1)])
@pytest.mark.parametrize("hard", [True, False])
def test_block_evaluation_matches_the_exact_optimum(block, runs, products, hard, monkeypatch):
    # The cubics are evaluated in blocks, a block inside few stretches run by run
    # (each run's cubic shifted to the run's start), others per sample. Small
    # blocks put knots at, next to and between block boundaries; a block longer
    # than the path evaluates the whole path per sample; a small product limit
    # splits each run's product into several (down to one row each).
    monkeypatch.setattr(laplace_module, "BLOCK", block)
    monkeypatch.setattr(laplace_module, "BLOCK_RUNS", runs)
    monkeypatch.setattr(laplace_module, "PRODUCT_VALUES", products)
    n = 203
    points = random_walk(n, 3, 9)
    indices = np.array([0, 15, 16, 17, 40, 63, 64, 130, 131, 202])
    targets = points[indices] + np.random.default_rng(3).normal(size=(len(indices), 3))
    for ends in ("keep", "free"):
        for subset in (indices, indices[1:-1], indices[[4]] if ends == "keep" else indices[4:6]):
            options = dict(hard=hard, omega=20.0, ends=ends)
            _, exact = exact_laplace(points, subset, targets[np.isin(indices, subset)],
                                     **options)
            result = laplace(points, subset, targets[np.isin(indices, subset)], **options)
            assert relative(result, exact, points) < 1e-12


@pytest.mark.parametrize("options", [{}, {"hard": False, "omega": 5.0}, {"weights": "scale"},
                                     {"ends": "free"}], ids=["hard", "soft", "scale", "free"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("row", [0, 4, 5, 9])
def test_a_non_finite_reference_is_named_without_warnings(options, bad, row):
    # The closed form checks the reference's values through its result's sum
    # (no pass over the input of its own); the message is the input check's.
    points = random_walk(10, 2, 0)
    points[row, 1] = bad
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        message = rf"^`points` contains a non-finite value in row {row}$"
        with pytest.raises(InputError, match=message):
            laplace(points, [0, 5, 9], np.zeros((3, 2)), **options)


def test_an_overflow_near_the_float_limit_is_one_error_without_numpy_warnings():
    import warnings

    import laptraj
    from laptraj.errors import SolverError

    P = np.column_stack([np.linspace(0.0, 1e308, 50), np.zeros(50)])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(SolverError, match="non-finite values"):
            laptraj.edit(P, [0, 49], np.array([[0.0, 0.0], [1e300, 0.0]]), stages=["laplace"])
        with pytest.raises(SolverError, match="non-finite values"):
            laplace(np.full((60, 2), -1.7e308), np.array([0, 59]), np.full((2, 2), 1.7e308))
    assert [str(w.message) for w in caught] == []


def test_block_layout_for_few_stretches_is_the_general_one(monkeypatch):
    # Few stretches lay out the blocks' runs and products in Python numbers; the
    # result must be the numpy layout's, block sizes, run limits and product
    # limits included.
    rng = np.random.default_rng(4)
    for trial in range(120):
        monkeypatch.setattr(laplace_module, "BLOCK", int(rng.choice([4, 16, 64, 16384])))
        monkeypatch.setattr(laplace_module, "BLOCK_RUNS", int(rng.choice([0, 1, 8, 16])))
        monkeypatch.setattr(laplace_module, "PRODUCT_VALUES", int(rng.choice([1, 100, 65536])))
        n = int(rng.integers(3, 3000 if trial % 10 else 100_000))
        k = int(rng.integers(1, min(n, 40)))
        starts = np.unique(np.append(0, rng.choice(np.arange(1, n), size=k - 1,
                                                   replace=False))).astype(np.intp)
        d = int(rng.integers(1, 5))
        group = min(laplace_module.GROUP, laplace_module.BLOCK)
        runs, blocks = laplace_module._runs(n, starts)
        plan = laplace_module._plan(n, runs, blocks, group, d)
        few_runs, few_plan = laplace_module._layout(n, starts, group, d)
        np.testing.assert_array_equal(few_runs, runs.reshape(-1, 3))
        assert few_plan == plan
