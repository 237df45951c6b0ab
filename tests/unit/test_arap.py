"""Tests of laptraj.solvers.arap and the arap stage: the relaxed ARAP objective (eqs 17-21)
and its solvers."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from laptraj.errors import ConstraintError, InputError
from laptraj.solvers.arap import (
    METHODS,
    angle_deviations,
    arap,
    arap_cost,
    geometry,
    length_ratios,
    linearization,
    lm,
    normal,
    objective,
    ratio_deviations,
    segment_angles,
    svd,
)
from laptraj.stages.arap import STAGE
from laptraj.stages.base import EditState
from laptraj.stages.laplace import laplace
from laptraj.stages.smooth import smooth
from tests.lasa import lasa_demo

MU = 0.1


# ------------------------------------------------------------------ helpers


def planar(angles, lengths, d=2, seed=0):
    """A polyline with given turning angles (signed) and segment lengths.

    Embedded in a random plane of R^d (random orthonormal pair, random
    offset), so the answer does not depend on the coordinate axes.
    """
    heading = np.concatenate(([0.0], np.cumsum(angles)))
    steps = np.stack((np.cos(heading), np.sin(heading)), axis=1) * np.asarray(lengths)[:, None]
    flat = np.vstack((np.zeros(2), np.cumsum(steps, axis=0)))
    rng = np.random.default_rng(seed)
    basis, _ = np.linalg.qr(rng.normal(size=(d, 2)))
    return flat @ basis.T + rng.normal(size=d)


def slow_cost(points, reference, mu):
    """Eq 21 term by term, in extended precision with arccos (angles kept moderate)."""
    p = np.asarray(points, dtype=np.longdouble)
    q = np.asarray(reference, dtype=np.longdouble)
    total = np.longdouble(0)
    for i in range(1, len(p) - 1):
        def angle(x, i=i):
            a, b = x[i] - x[i - 1], x[i + 1] - x[i]
            c = np.dot(a, b) / np.sqrt(np.dot(a, a) * np.dot(b, b))
            return np.arccos(np.clip(c, -1, 1))

        def ratio(x, i=i):
            return np.sqrt(np.dot(x[i + 1] - x[i], x[i + 1] - x[i])) / np.sqrt(
                np.dot(x[i] - x[i - 1], x[i] - x[i - 1]))

        theta = angle(q) - angle(p)
        gamma = max(ratio(q) / ratio(p), ratio(p) / ratio(q)) - 1
        total += theta**2 + mu * gamma**2
    return float(total)


def compressing_edit(reference, via_shift=0.25, end_pull=0.3):
    """Start fixed, end pulled toward the start, the middle sample displaced sideways."""
    n = len(reference)
    fixed = np.array([0, n // 2, n - 1])
    targets = reference[fixed].copy()
    targets[2] = reference[-1] + end_pull * (reference[0] - reference[-1])
    extent = float(np.max(np.ptp(reference, axis=0)))
    side = np.zeros(reference.shape[1])
    side[:2] = (0.6, -0.8)
    targets[1] = reference[n // 2] + via_shift * extent * side
    return fixed, targets


def lasa_problem(shape, demo=0, step=1):
    reference = lasa_demo(shape, demo)[0][::step]
    fixed, targets = compressing_edit(reference)
    return reference, laplace(reference, fixed, targets), fixed


def rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


def quiet_arap(*args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return arap(*args, **kwargs)


# ------------------------------------------------------------- the objective


def test_cost_matches_extended_precision_term_by_term_computation():
    rng = np.random.default_rng(1)
    for d in (2, 3, 4):
        reference = np.cumsum(rng.normal(size=(40, d)), axis=0)
        points = reference + 0.2 * rng.normal(size=(40, d))
        expected = slow_cost(points, reference, 0.3)
        assert arap_cost(points, reference, 0.3) == pytest.approx(expected, rel=1e-11)


def test_cost_of_known_angles_and_lengths_in_any_plane():
    rng = np.random.default_rng(2)
    alpha = rng.uniform(-1.5, 1.5, 30)
    beta = alpha + rng.uniform(-0.2, 0.2, 30)
    lengths_ref = rng.uniform(0.5, 2.0, 31)
    lengths_mod = lengths_ref * rng.uniform(0.7, 1.4, 31)
    r_ref = lengths_ref[1:] / lengths_ref[:-1]
    r_mod = lengths_mod[1:] / lengths_mod[:-1]
    gamma = np.maximum(r_ref / r_mod, r_mod / r_ref) - 1
    expected = np.sum((np.abs(alpha) - np.abs(beta)) ** 2 + MU * gamma**2)
    for d in (2, 3, 4):
        reference = planar(alpha, lengths_ref, d, seed=d)
        points = planar(beta, lengths_mod, d, seed=10 + d)
        assert arap_cost(points, reference, MU) == pytest.approx(expected, rel=1e-12)


def test_similar_and_mirrored_copies_cost_nothing():
    reference, _ = lasa_demo("GShape", 0)
    c, s = math.cos(0.7), math.sin(0.7)
    copy = 3.5 * reference @ np.array([[c, -s], [s, c]]) + [10.0, -4.0]
    assert arap_cost(copy, reference) < 1e-20
    # Eq 17 is unsigned: a mirror image has the same angles and ratios.
    assert arap_cost(reference * [1.0, -1.0], reference) < 1e-20


def test_tiny_angles_are_resolved_where_arccos_returns_zero():
    """Turns of 1e-9 rad: arccos of the clipped cosine gives 0, atan2 keeps them."""
    turns = np.full(50, 1e-9)
    reference = planar(turns, np.ones(51), d=3)
    straight = planar(np.zeros(50), np.ones(51), d=3)
    assert np.allclose(segment_angles(reference), 1e-9, rtol=1e-5)
    assert arap_cost(straight, reference, 0.0) == pytest.approx(50 * 1e-18, rel=1e-4)


def test_metrics_add_up_to_the_cost_and_have_documented_shapes():
    reference, start, _ = lasa_problem("Sshape", step=10)
    theta, gamma = angle_deviations(start, reference), ratio_deviations(start, reference)
    assert theta.shape == gamma.shape == (len(reference) - 2,)
    assert np.all(gamma >= 0)
    assert np.sum(theta**2 + 0.5 * gamma**2) == pytest.approx(arap_cost(start, reference, 0.5))
    assert segment_angles(reference).shape == length_ratios(reference).shape == theta.shape
    assert arap_cost(reference[:2], reference[:2]) == 0.0


def test_degenerate_segments_leave_their_terms_out_without_nan():
    reference = planar(np.full(9, 0.3), np.ones(10), d=2)
    reference = np.insert(reference, 5, reference[5], axis=0)  # samples 5 and 6 coincide
    # Segment 5 is degenerate: the terms at samples 5 and 6 (entries 4 and 5) are undefined.
    angles, ratios = segment_angles(reference), length_ratios(reference)
    assert np.isnan(angles[[4, 5]]).all() and np.isnan(ratios[[4, 5]]).all()
    assert np.isfinite(np.delete(angles, [4, 5])).all()
    moved = reference + 0.01 * np.random.default_rng(3).normal(size=reference.shape)
    theta, gamma = angle_deviations(moved, reference), ratio_deviations(moved, reference)
    assert theta[4] == theta[5] == gamma[4] == gamma[5] == 0.0
    assert np.isfinite(arap_cost(moved, reference))
    # A collapsed segment in the modified trajectory: large but finite.
    collapsed = moved.copy()
    collapsed[2] = collapsed[1]
    assert np.isfinite(arap_cost(collapsed, moved))


# --------------------------------------------------------------- derivatives


def numeric_gradient(cost, x, h=1e-6):
    grad = np.zeros(x.size)
    for k in range(x.size):
        e = np.zeros(x.size)
        e[k] = h
        grad[k] = (cost(x + e) - cost(x - e)) / (2 * h)
    return grad


def assembled(points, terms, second_order=False):
    n, d = points.shape
    system = normal._NormalEquations(n, d, np.ones(n, dtype=bool))
    edges = geometry._edges(points.T.copy(), terms.tol)
    lin = linearization._linearize(edges, terms, math.sqrt(MU), second_order)
    g, edge_blocks = linearization._sample_gradients(lin)
    band, grad, _ = system.assemble(g, lin.r, edge_blocks)
    full = np.zeros((n * d, n * d))
    u = system.u
    for k in range(u + 1):
        idx = np.arange(k, n * d)
        full[idx - k, idx] = full[idx, idx - k] = band[u - k, k:]
    return full, grad


@pytest.mark.parametrize("d", [2, 3, 4])
def test_analytic_gradient_matches_finite_differences(d):
    rng = np.random.default_rng(4 + d)
    reference = np.cumsum(rng.normal(size=(10, d)), axis=0)
    points = reference + 0.3 * rng.normal(size=(10, d))
    terms = objective._reference_terms(reference)
    _, grad = assembled(points, terms)

    def cost(x):
        return objective._cost_and_edges(x.reshape(10, d).T.copy(), terms, math.sqrt(MU))[0]

    assert np.allclose(2 * grad, numeric_gradient(cost, points.ravel()), rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize(("d", "signed"), [(2, False), (2, True), (3, False), (4, False)])
def test_newton_hessian_matches_finite_differences_in_any_dimension(d, signed):
    rng = np.random.default_rng(5 + d)
    reference = np.cumsum(rng.normal(size=(8, d)), axis=0)
    points = reference + 0.3 * rng.normal(size=(8, d))
    terms = objective._reference_terms(reference, signed=signed)
    hessian, _ = assembled(points, terms, second_order=True)

    def grad(x):
        return 2 * assembled(x.reshape(8, d), terms)[1]

    numeric = np.stack([(grad(points.ravel() + h) - grad(points.ravel() - h)) / 2e-6
                        for h in 1e-6 * np.eye(8 * d)])
    assert np.allclose(2 * hessian, numeric, rtol=1e-5, atol=1e-5)


def test_collinear_segments_have_finite_one_sided_derivatives():
    for d in (2, 3):
        reference = planar(np.full(6, 0.2), np.ones(7), d)
        straight = planar(np.zeros(6), np.ones(7), d, seed=5)
        terms = objective._reference_terms(reference)
        _, grad = assembled(straight, terms)
        assert np.all(np.isfinite(grad)) and np.abs(grad).max() > 0


# ------------------------------------------------------------------ solvers


@pytest.mark.parametrize("method", ["relaxed", "relaxed-fast"])
def test_cost_never_increases_over_random_and_lasa_starts(method):
    rng = np.random.default_rng(6)
    cases = []
    for d in (2, 3):
        reference = np.cumsum(rng.normal(size=(60, d)), axis=0)
        cases.append((reference, reference + 0.5 * rng.normal(size=(60, d)), [0, 30, 59]))
    cases += [lasa_problem(shape) for shape in ("GShape", "Multi_Models_1", "Zshape")]
    for reference, start, fixed in cases:
        result = quiet_arap(start, reference, fixed, method=method)
        assert arap_cost(result, reference) <= arap_cost(start, reference)
        assert np.array_equal(result[fixed], np.asarray(start)[fixed])


def test_svd_arap_energy_never_increases_and_fixed_samples_stay():
    reference, start, fixed = lasa_problem("Angle", step=5)
    edges = np.diff(reference, axis=0)
    energies = []
    for iterations in (1, 5, 25):
        result = quiet_arap(start, reference, fixed, method="svd", max_iterations=iterations)
        rotations = svd._fit_rotations(edges, np.diff(result, axis=0))
        energies.append(svd._svd_energy(result, reference, rotations))
        assert np.array_equal(result[fixed], start[fixed])
    assert energies[0] >= energies[1] >= energies[2]


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("d", [2, 3])
def test_unmodified_reference_is_returned(method, d):
    reference, _ = lasa_demo("Khamesh", 0)
    if d == 3:
        reference = np.column_stack((reference, 0.1 * reference[:, 0] ** 2 / 40.0))
    fixed = [0, 300, 999]
    result = arap(reference, reference, fixed, method=method)
    assert np.allclose(result, reference, rtol=0, atol=1e-12)


def test_stage_holds_targets_and_returns_reference_when_unmodified():
    reference, _ = lasa_demo("Leaf_1", 0)
    fixed = np.array([0, 400, 999])
    state = EditState.start(reference, fixed, reference[fixed])
    for method in METHODS:
        params = {**STAGE.defaults(), "method": method}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # svd: slow to converge
            out = STAGE.run(state.replace(points=reference + 1e-3), params)
        assert np.array_equal(out.points[fixed], reference[fixed])
        assert np.allclose(STAGE.run(state, params).points, reference, atol=1e-12)
    assert {p.name: p.flag for p in STAGE.params} == {
        "method": "--arap", "mu": "--mu", "max_iterations": "--arap-iterations",
        "tolerance": None}


@pytest.mark.parametrize("shape,demo", [("Multi_Models_1", 3), ("JShape", 0)])
def test_near_zero_lasa_segments(shape, demo):
    """These demos have 5e-5 segments against spans of ~40."""
    reference, start, fixed = lasa_problem(shape, demo)
    assert np.min(np.linalg.norm(np.diff(reference, axis=0), axis=1)) < 1e-4
    for method in METHODS:
        result = quiet_arap(start, reference, fixed, method=method)
        assert np.all(np.isfinite(result))
        if method != "svd":
            assert arap_cost(result, reference) <= 0.1 * arap_cost(start, reference)


@pytest.mark.parametrize("d", [2, 3, 4])
def test_duplicates_and_straight_stretches_in_any_dimension(d):
    rng = np.random.default_rng(7 + d)
    turns = np.concatenate((np.zeros(30), np.full(30, 0.05), np.zeros(19)))
    reference = planar(turns, np.ones(80), d)
    reference = np.insert(reference, [10, 10, 50], reference[[10, 10, 50]], axis=0)
    n = len(reference)
    fixed = np.array([0, n // 2, n - 1])
    targets = reference[fixed] + rng.normal(size=(3, d))
    start = laplace(reference, fixed, targets)
    for method in METHODS:
        result = quiet_arap(start, reference, fixed, method=method)
        cost = arap_cost(result, reference)
        assert np.all(np.isfinite(result)) and math.isfinite(cost)
        if method != "svd":
            assert cost <= arap_cost(start, reference)


def least_squares_cost(start, reference, fixed, tolerance=1e-12):
    """Eq-21 cost scipy's least_squares (trf, banded Jacobian) reaches on the smooth residual."""
    from scipy.optimize import least_squares

    n, d = reference.shape
    free = np.setdiff1d(np.arange(n), fixed)
    terms = objective._reference_terms(reference)

    def residuals(x):
        points = start.copy()
        points[free] = x.reshape(-1, d)
        edges = geometry._edges(points.T.copy(), terms.tol)
        theta, s, _ = objective._residuals(edges.units[:, :-1], edges.lengths[:-1],
                                        edges.units[:, 1:], edges.lengths[1:], terms,
                                        math.sqrt(MU))
        return np.concatenate((theta, s))

    # residual t (its angle row t and its length row n - 2 + t) depends on samples t, t + 1
    # and t + 2 only: perturbing every third free sample at once gives the whole Jacobian in
    # 3 d pairs of central differences; (row, free sample) pairs of each group, once
    touched = []
    for group in range(3):
        members = np.flatnonzero(free % 3 == group)
        pairs = [(r, m) for m in members for t in range(free[m] - 2, free[m] + 1)
                 if 0 <= t < n - 2 for r in (t, n - 2 + t)]
        rows, owners = np.array(pairs, dtype=int).reshape(-1, 2).T
        touched.append((members, rows, owners))

    def jacobian(x):
        out = np.zeros((2 * (n - 2), x.size))
        steps = np.cbrt(np.finfo(float).eps) * np.maximum(1.0, np.abs(x))
        for members, rows, owners in touched:
            for axis in range(d):
                cols = d * members + axis
                up, down = x.copy(), x.copy()
                up[cols] += steps[cols]
                down[cols] -= steps[cols]
                diff = residuals(up) - residuals(down)
                owned = d * owners + axis
                out[rows, owned] = diff[rows] / (2 * steps[owned])
        return out

    fitted = least_squares(residuals, start[free].ravel(), jac=jacobian, method="trf",
                           ftol=tolerance, xtol=tolerance, gtol=tolerance)
    return 2 * fitted.cost  # least_squares reports half the sum of squares


def test_exact_beats_scipy_least_squares_with_the_smooth_residual():
    reference, start, fixed = lasa_problem("Sshape", step=5)  # n = 200
    ours = arap_cost(arap(start, reference, fixed), reference)
    assert ours <= least_squares_cost(start, reference, fixed) * (1 + 1e-9)


def test_fast_method_cost_gap_to_exact():
    """Measured gaps (fast / exact eq-21 cost), LASA compressing edit, n = 1000:
    Sine 1.00, Angle 1.00, Worm 1.00, JShape 1.06, Sshape 1.09, GShape 1.18,
    Zshape 3.5, Leaf_1 45 (the exact solver's signed-angle path finds a far
    better minimum there). benchmarks/arap_bench.py (GShape resampled): 1.005
    at n = 1e3; 1.015 at 1e4 and 74 at 1e5 with a single descent on the full
    problem, 1.002 and 1.0025 coarse to fine.
    """
    for shape in ("Sine", "JShape"):
        reference, start, fixed = lasa_problem(shape)
        exact = arap_cost(arap(start, reference, fixed), reference)
        fast = arap_cost(arap(start, reference, fixed, method="relaxed-fast"), reference)
        assert exact <= fast * (1 + 1e-9)
        assert fast <= 1.2 * exact


def long_cshape_edit():
    """LASA CShape resampled to 6000 samples, its compressing edit and Laplace start."""
    reference = lasa_demo("CShape", 0)[0]
    index = np.linspace(0, 999, 6000)
    reference = np.column_stack([np.interp(index, np.arange(1000), c) for c in reference.T])
    fixed, targets = compressing_edit(reference)
    return reference, fixed, laplace(reference, fixed, targets)


def test_long_trajectory_is_solved_coarse_to_fine():
    reference, fixed, start = long_cshape_edit()
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        result = arap(start, reference, fixed)
    assert arap_cost(result, reference) < 0.01 * arap_cost(start, reference)


def test_long_trajectory_fast_method_is_solved_coarse_to_fine():
    # Above MULTILEVEL_SIZE relaxed-fast descends coarse to fine like the exact
    # solver, and its fine descent (the paper's restrictions) starts from the
    # interpolated coarse result: measured 1.0017x the exact solver's cost here in
    # 12 sweeps. The minima of the two routes differ (a single descent on the full
    # problem, relaxed-fast before, ends at 0.88x the exact cost on this edit and at
    # 79x on the benchmark's n = 1e5 one), so this checks the route, not the lottery.
    from laptraj.solvers.arap.fast import _fast_descent
    from laptraj.solvers.arap.lm import MULTILEVEL_SIZE

    reference, fixed, start = long_cshape_edit()
    assert len(start) > MULTILEVEL_SIZE
    exact = arap_cost(arap(start, reference, fixed), reference)
    fast, report = arap(start, reference, fixed, method="relaxed-fast", full_output=True)
    cost = arap_cost(fast, reference)
    assert exact <= cost * (1 + 1e-9) and cost <= 1.01 * exact
    assert report.converged and report.cost_end == pytest.approx(cost, rel=1e-12)
    free = np.ones(len(start), dtype=bool)
    free[fixed] = False
    single, single_report = _fast_descent(start, reference, free, np.sqrt(0.1), 100, 1e-10)
    assert arap_cost(single, reference) != pytest.approx(cost, rel=1e-3)  # another route


def test_paper_claims_arap_beats_laplace_on_lasa():
    """Figs 6-7: relaxed ARAP keeps angles and length ratios better than Laplace. Measured
    on all 30 LASA shapes with this edit: RMS theta 3.1-370x lower (Trapezoid least), RMS
    gamma 1.8-150x lower (Trapezoid least)."""
    for shape in ("GShape", "Sshape", "Worm", "Trapezoid"):
        reference, start, fixed = lasa_problem(shape)
        result = arap(start, reference, fixed)
        for metric, factor in ((angle_deviations, 3.0), (ratio_deviations, 1.5)):
            assert rms(metric(result, reference)) * factor < rms(metric(start, reference))


def test_paper_claims_laplace_beats_one_smoothing_iteration():
    """Fig. 7: one smoothing iteration is worse than Laplace. Measured: on LASA (1000
    samples) this holds for RMS gamma on 29 of 30 shapes (not PShape), but RMS theta is
    lower after smoothing on 19 of 30, because one iteration barely changes a densely
    sampled curve's turning angles; the claim concerns distinctive corners, checked on a
    cornered zigzag (RMS theta: ARAP 0.004, Laplace 0.13, smoothing 0.45;
    RMS gamma 0.02, 0.12, 0.34)."""
    for shape in ("GShape", "Sshape", "Worm", "Leaf_1"):
        reference, start, fixed = lasa_problem(shape)
        smoothed = smooth(start, fixed, 1)
        assert rms(ratio_deviations(start, reference)) < rms(ratio_deviations(smoothed, reference))
    legs = np.repeat(np.array([[1.0, 0.0], [0.0, 1.0]] * 3)[:5], 20, axis=0)
    zigzag = np.vstack((np.zeros(2), np.cumsum(legs, axis=0)))  # 5 legs of 20 unit steps
    fixed = np.array([0, 50, 100])
    targets = zigzag[fixed] + [[0.0, 0.0], [3.0, -4.0], [0.0, 0.0]]
    targets[2] += 0.3 * (zigzag[0] - zigzag[-1])
    start = laplace(zigzag, fixed, targets)
    smoothed = smooth(start, fixed, 1)
    result = arap(start, zigzag, fixed)
    for metric in (angle_deviations, ratio_deviations):
        values = [rms(metric(p, zigzag)) for p in (result, start, smoothed)]
        assert values[0] < values[1] < values[2]


def test_non_convergence_warns_and_returns_a_better_iterate():
    reference, start, fixed = lasa_problem("Sshape", step=4)
    for method in METHODS:
        with pytest.warns(RuntimeWarning, match=r"arap \(.*\) did not converge in 1 iterations"):
            result = arap(start, reference, fixed, method=method, max_iterations=1)
        assert np.all(np.isfinite(result))
        if method != "svd":
            assert arap_cost(result, reference) < arap_cost(start, reference)


# ------------------------------------------------------- d >= 3, d = 1, planar


def lifted(reference, d=3, amplitude=0.3):
    """A 2-D curve lifted to d dimensions: z = amplitude sin(arc length), then cos(0.7 s)."""
    s = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(reference, axis=0), axis=1))))
    extra = [amplitude * np.sin(s), amplitude * np.cos(0.7 * s)][: d - 2]
    return np.column_stack((reference, *extra))


def helix(n, d=3):
    t = np.linspace(0.0, 6 * np.pi, n)
    columns = [np.cos(t), np.sin(t), 0.3 * t, 0.2 * np.sin(2 * t)][:d]
    return np.column_stack(columns)


def random_walk_edit(n, d, seed=7):
    """The random walk of the arap issue: start, sample 70 and end moved."""
    points = np.cumsum(np.random.default_rng(seed).normal(size=(n, d)), axis=0)
    targets = np.zeros((3, d))
    targets[0, :3] = [1.0, 2.0, 3.0]
    targets[1] = points[70]
    targets[1, :3] += [0.5, -0.5, 0.25]
    targets[2, :3] = [-4.0, 5.0, 6.0]
    return points, targets


def strict_arap(*args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return arap(*args, **kwargs)


def test_default_pipeline_converges_on_a_3d_random_walk():
    """The issue's example: it used to stop at 100 iterations with a warning (cost 0.053)."""
    from laptraj.pipeline import edit

    points, targets = random_walk_edit(150, 3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        state = edit(points, [0, 70, -1], targets, params={"laplace": {"weights": "scale"}})
        start = edit(points, [0, 70, -1], targets, stages=("align", "laplace"),
                     params={"laplace": {"weights": "scale"}}).points
    assert np.array_equal(state.points[[0, 70, -1]], targets)
    # Eq 21 does not see torsion: in 3-D its minimum is 0 (least_squares reaches 2e-27).
    assert arap_cost(state.points, state.reference) < 1e-20 * arap_cost(start, state.reference)


@pytest.mark.parametrize("case", ["walk-3", "walk-4", "lasa-3", "lasa-4", "helix-3", "helix-4"])
@pytest.mark.parametrize("n", [150, 1000])
def test_edits_in_3d_and_4d_converge_without_warning(case, n):
    kind, d = case.split("-")
    d = int(d)
    if kind == "walk":
        reference, targets = random_walk_edit(n, d, seed=7 + d)
        fixed = np.array([0, 70, n - 1])
        start = laplace(reference, fixed, targets)
    else:
        if kind == "lasa":
            demo = lasa_demo("GShape", 0)[0]
            index = np.linspace(0, len(demo) - 1, n)
            reference = lifted(np.column_stack([np.interp(index, np.arange(len(demo)), c)
                                                for c in demo.T]), d)
        else:
            reference = helix(n, d)
        fixed, targets = compressing_edit(reference)
        start = laplace(reference, fixed, targets)
    result = strict_arap(start, reference, fixed)
    assert np.array_equal(result[fixed], start[fixed])
    # Measured: 1e-22 - 1e-29, the rounding floor (from 1e-3 - 180 at the start).
    assert arap_cost(result, reference) < 1e-15 * arap_cost(start, reference)


@pytest.mark.parametrize("case", ["walk-80-3", "walk-80-4", "short-6-3", "short-7-3",
                                  "short-8-3", "short-6-4"])
def test_3d_cost_is_not_above_least_squares(case):
    """Problems scipy's least_squares solves to its tolerance in well under a second.

    The random walks have a zero minimum (least_squares: 1e-20, ours: 1e-29); the short
    walks (3 of 6 - 8 samples fixed) a nonzero one (0.0005 - 0.05), which both reach.
    """
    kind, n, d = case.split("-")
    n, d = int(n), int(d)
    if kind == "walk":
        reference, targets = random_walk_edit(n, d)
        fixed = np.array([0, 70, n - 1])
    else:
        rng = np.random.default_rng(4)
        reference = np.cumsum(rng.normal(size=(n, d)), axis=0)
        fixed = np.array([0, n // 2, n - 1])
        targets = reference[fixed] + rng.normal(size=(3, d))
    start = laplace(reference, fixed, targets)
    ours = arap_cost(strict_arap(start, reference, fixed), reference)
    assert ours <= least_squares_cost(start, reference, fixed) * (1 + 1e-9) + 1e-24


@pytest.mark.parametrize("tip", [0.0, np.pi])
def test_cone_curvature_makes_the_model_exact_along_a_tilt(tip):
    """Near-collinear joints: Gauss-Newton misses the tilt's effect, the cone term does not."""
    angle = abs(tip - 1e-3)
    reference = planar([abs(tip - 1.2e-3)], [1.0, 1.5], d=3, seed=1)
    points = planar([angle], [1.0, 1.4], d=3, seed=1)
    terms = objective._reference_terms(reference)
    edges = geometry._edges(points.T.copy(), terms.tol)
    lin = linearization._linearize(edges, terms, math.sqrt(MU))
    g, _ = linearization._sample_gradients(lin)
    cone = lm._cone(edges, terms)
    axis = cone.plane[:, :, 0] @ np.random.default_rng(2).normal(size=3)
    move = np.zeros((3, 3))
    move[:, 2] = 4 * min(angle, np.pi - angle) * 1.4 * axis / np.linalg.norm(axis)
    curvature = lm._cone_curvature(cone, terms, g, move)
    tilt = np.linalg.norm(move[:, 2]) / 1.4
    linear = lin.r[0, 0] + np.sum(g[0, :, :, 0].T * move)
    after = geometry._edges(points.T + move, terms.tol)
    theta = objective._residuals(after.units[:, :1], after.lengths[:1], after.units[:, 1:],
                              after.lengths[1:], terms, 1.0)[0][0]
    assert theta**2 - linear**2 > 10 * linear**2  # Gauss-Newton's model is far off
    assert linear**2 + curvature[0] * tilt**2 == pytest.approx(theta**2, rel=1e-3)


def test_one_dimensional_trajectories_keep_their_reversals_and_fit_the_ratios():
    """In 1-D every angle is 0 or pi; only the length ratios can be fitted."""
    rng = np.random.default_rng(11)
    steps = rng.uniform(0.5, 1.5, 60) * np.where(np.arange(60) < 40, 1.0, -1.0)
    reference = np.concatenate(([0.0], np.cumsum(steps)))[:, None]  # one reversal
    assert np.array_equal(np.flatnonzero(segment_angles(reference)), [39])
    assert segment_angles(reference)[39] == np.pi
    assert np.allclose(length_ratios(reference), np.abs(steps[1:] / steps[:-1]))
    fixed = np.array([0, 30, 60])
    start = laplace(reference, fixed, reference[fixed] + [[0.0], [4.0], [-3.0]])
    assert np.array_equal(segment_angles(start), segment_angles(reference))
    before = arap_cost(start, reference)
    for method in METHODS:
        result = strict_arap(start, reference, fixed, method=method)
        assert np.array_equal(result[fixed], start[fixed]) and np.all(np.isfinite(result))
        assert np.array_equal(segment_angles(result), segment_angles(reference))
        if method == "relaxed":
            cost = arap_cost(result, reference)
            assert cost < 2e-3 * before  # measured 9.8e-4 x
            longer = arap(start, reference, fixed, max_iterations=2000, tolerance=0.0)
            assert cost <= arap_cost(longer, reference) * (1 + 1e-9)
    short = reference[:21]  # least_squares is slow in 1-D: a shorter one
    fixed = np.array([0, 10, 20])
    start = laplace(short, fixed, short[fixed] + [[0.0], [2.0], [-1.0]])
    ours = arap_cost(strict_arap(start, short, fixed), short)
    assert ours <= least_squares_cost(start, short, fixed) * (1 + 1e-9)


def test_default_pipeline_runs_on_1d_trajectories():
    from laptraj.pipeline import edit

    x = np.cumsum(np.random.default_rng(1).uniform(0.5, 1.5, 50))[:, None]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        state = edit(x, [0, 25, -1], [[0.0], [x[25, 0] + 3.0], [x[-1, 0] - 5.0]])
    assert state.points.shape == (50, 1) and np.all(np.isfinite(state.points))
    assert arap_cost(state.points, state.reference) < arap_cost(
        edit(x, [0, 25, -1], [[0.0], [x[25, 0] + 3.0], [x[-1, 0] - 5.0]],
             stages=("align", "laplace")).points, state.reference)


def test_planar_edit_in_3d_is_solved_in_its_plane():
    reference, start, fixed = lasa_problem("Sshape", step=5)
    basis, _ = np.linalg.qr(np.random.default_rng(3).normal(size=(3, 2)))
    embed = lambda p: p @ basis.T + [1.0, -2.0, 0.5]  # noqa: E731
    flat = arap(start, reference, fixed)
    result = strict_arap(embed(start), embed(reference), fixed)
    offset = result - [1.0, -2.0, 0.5]
    assert np.abs(offset - offset @ basis @ basis.T).max() < 1e-12  # stays in the plane
    # The 2-D solve itself varies by ~1e-7 under a rotation of the axes (its tolerance).
    assert np.allclose(result, embed(flat), rtol=0, atol=1e-5)
    assert arap_cost(result, embed(reference)) == pytest.approx(arap_cost(flat, reference),
                                                                rel=1e-9)


@pytest.mark.parametrize("shape", ["GShape", "Worm", "JShape_2", "Sshape"])
def test_svd_finishes_lasa_edits_without_warning(shape):
    """Measured on the 210 LASA demos with this edit: 17 rounds (median), 75 at most."""
    reference, start, fixed = lasa_problem(shape)
    result = strict_arap(start, reference, fixed, method="svd")
    _, report = svd._svd_arap(start, reference, fixed, 100, 1e-10)
    assert report.converged and report.iterations < 100
    length = np.sum(np.linalg.norm(np.diff(reference, axis=0), axis=1))
    again, _ = svd._svd_arap(result, reference, fixed, 1, 0.0)  # one more round
    assert np.max(np.linalg.norm(again - result, axis=1)) <= svd.SVD_STEP_TOLERANCE * length


# --------------------------------------------------------------- validation


@pytest.mark.parametrize(
    "kwargs,error,message",
    [
        ({"points": np.zeros((5, 2)), "reference": np.zeros((6, 2))}, InputError,
         r"Expected `reference` with the shape of `points` \(5, 2\), got shape \(6, 2\)"),
        ({"points": np.zeros(5), "reference": np.zeros(5)}, InputError,
         r"Expected `points` with shape \(n, d\), got shape \(5,\)$"),
        ({"points": np.full((5, 2), np.nan)}, InputError,
         r"`points` contains a non-finite value in row 0$"),
        ({"fixed": [0, 5]}, ConstraintError,
         r"`fixed` index 5 is out of range: expected -5 <= index < 5"),
        ({"fixed": [0.5]}, InputError, r"`fixed` indices must be integers"),
        ({"method": "rigid"}, InputError,
         r"`method` must be one of relaxed, relaxed-fast, svd, got 'rigid'"),
        ({"mu": -1.0}, InputError, r"`mu` must be a finite number >= 0, got -1.0"),
        ({"max_iterations": 0}, InputError, r"`max_iterations` must be at least 1, got 0"),
        ({"tolerance": float("nan")}, InputError, r"`tolerance` must be a finite number"),
        ({"method": "svd", "fixed": []}, ConstraintError,
         r"arap method 'svd' needs at least one fixed sample, got none"),
    ],
)
def test_invalid_input_messages(kwargs, error, message):
    args = {"points": np.arange(10.0).reshape(5, 2) ** 1.5, "reference": None, "fixed": [0, 4]}
    args.update(kwargs)
    if args["reference"] is None:
        args["reference"] = np.ones_like(args["points"]) + np.arange(5)[:, None] ** 2
    with pytest.raises(error, match=message):
        arap(args.pop("points"), args.pop("reference"), args.pop("fixed"), **args)


def test_cost_rejects_bad_mu():
    with pytest.raises(InputError, match=r"`mu` must be a number, got 'a'"):
        arap_cost(np.zeros((3, 2)), np.zeros((3, 2)), "a")


@pytest.mark.parametrize("d", [1, 2, 3])
@pytest.mark.parametrize("second_order", [False, True])
def test_edge_assembly_matches_a_dense_normal_matrix(second_order, d):
    # The banded system from the edge gradients against J^T J (+ curvature)
    # built densely from the per-sample gradients, with fixed samples removed.
    from laptraj.solvers.arap.linearization import _edge_to_sample_blocks

    rng = np.random.default_rng(12)
    n = 9
    reference = np.cumsum(rng.normal(size=(n, d)), axis=0)
    points = reference + 0.3 * rng.normal(size=(n, d))
    terms = objective._reference_terms(reference)
    edges = geometry._edges(points.T.copy(), terms.tol)
    lin = linearization._linearize(edges, terms, math.sqrt(MU), second_order)
    g, _ = linearization._sample_gradients(lin)
    blocks = None if lin.haa is None else _edge_to_sample_blocks(lin.haa, lin.hbb, lin.hab)
    free = np.ones(n, dtype=bool)
    free[[0, 4]] = False
    system = normal._NormalEquations(n, d, free)
    band, grad, diag = system.assemble_edges(lin.x, lin.y, lin.r, blocks)
    m = n - 2
    jacobian = np.zeros((len(g), m, n * d))
    hessian = np.zeros((n * d, n * d))
    for t in range(m):
        for j in range(3):
            jacobian[:, t, (t + j) * d : (t + j + 1) * d] = g[:, j, :, t]
        for (i, j), block in (blocks or {}).items():
            rows, cols = slice((t + i) * d, (t + i + 1) * d), slice((t + j) * d, (t + j + 1) * d)
            hessian[rows, cols] += block[:, :, t]
            if i != j:
                hessian[cols, rows] += block[:, :, t].T
    gauss_newton = sum(jacobian[r].T @ jacobian[r] for r in range(len(g)))
    expected = gauss_newton + hessian
    expected_grad = sum(jacobian[r].T @ lin.r[r] for r in range(2))
    fixed = np.flatnonzero(np.repeat(~free, d))
    expected[fixed, :] = expected[:, fixed] = 0.0
    expected[fixed, fixed] = 1.0
    expected_grad[fixed] = 0.0
    full = np.zeros_like(expected)
    u = system.u
    for k in range(u + 1):
        idx = np.arange(k, n * d)
        full[idx - k, idx] = full[idx, idx - k] = band[u - k, k:]
    np.testing.assert_allclose(full, expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max())
    np.testing.assert_allclose(grad, expected_grad, rtol=1e-12, atol=1e-14)
    gn_diag = np.diagonal(gauss_newton).copy()
    gn_diag[fixed] = 0.0
    np.testing.assert_allclose(diag, gn_diag, rtol=1e-12, atol=1e-14)
    # the generic assembly from per-sample gradients agrees, and so do the
    # 2-D Newton terms passed on the edges
    generic = normal._NormalEquations(n, d, free).assemble(g, lin.r, blocks)
    for ours, theirs in zip((band, grad, diag), generic, strict=True):
        np.testing.assert_allclose(ours, theirs, rtol=1e-12, atol=1e-14)
    if lin.hab is None:  # 1-D and 2-D: the Newton terms act on the edges a and b only
        on_edges = normal._NormalEquations(n, d, free).assemble_edges(
            lin.x, lin.y, lin.r, None, None if lin.haa is None else (lin.haa, lin.hbb))
        for ours, edge in zip((band, grad, diag), on_edges, strict=True):
            np.testing.assert_allclose(ours, edge, rtol=1e-12, atol=1e-14)


def test_one_blas_thread_sets_and_restores_openblas():
    from pathlib import Path

    from laptraj.solvers.blas_threads import _controls, one_blas_thread

    maps = Path("/proc/self/maps")
    loaded = maps.exists() and "openblas" in maps.read_text().lower()
    controls = _controls()
    assert bool(controls) == loaded  # every loaded OpenBLAS is found (Linux wheels)
    before = [get() for get, _ in controls]
    try:
        for _, set_threads in controls:  # the suite runs with one thread: start from two
            set_threads(2)  # (a library started with one thread may stay at one)
        raised = [get() for get, _ in controls]
        with one_blas_thread():
            assert [get() for get, _ in controls] == [1] * len(controls)
        assert [get() for get, _ in controls] == raised
    finally:
        for (_, set_threads), threads in zip(controls, before, strict=True):
            set_threads(threads)


def test_an_openblas_loaded_after_the_first_look_is_found(monkeypatch):
    """The controls are looked up again once a module was imported since the last look."""
    import sys

    from laptraj.solvers import blas_threads

    monkeypatch.setattr(blas_threads, "_FOUND", [-1, ()])
    looks = []
    monkeypatch.setattr(blas_threads, "_look_up", lambda: looks.append(1) or (len(looks),))
    assert blas_threads._controls() == (1,)
    assert blas_threads._controls() == (1,)  # nothing imported: no second look
    monkeypatch.setitem(sys.modules, "laptraj_test_stand_in_module", object())
    assert blas_threads._controls() == (2,)
    assert len(looks) == 2


@pytest.mark.parametrize("signed", [False, True])
@pytest.mark.parametrize("second_order", [False, True])
def test_planar_system_is_the_edge_assembly(second_order, signed):
    # The 2-D system built straight from the residuals equals _linearize followed
    # by assemble_edges, on a curve with duplicate samples, a straight stretch and
    # a segment collapsed in the modified curve.
    from laptraj.solvers.arap.planar import _planar_system

    rng = np.random.default_rng(21)
    n = 30
    reference = np.cumsum(rng.normal(size=(n, 2)), axis=0)
    reference[5] = reference[4]
    reference[12:16] = reference[12] + np.outer(np.arange(4), [1.0, 2.0])
    points = reference + 0.05 * rng.normal(size=(n, 2))
    points[20] = points[19]
    points[12:16] = reference[12:16]
    terms = objective._reference_terms(reference, signed=signed)
    edges = geometry._edges(points.T.copy(), terms.tol)
    free = np.ones(n, dtype=bool)
    free[[0, 9, n - 1]] = False
    lin = linearization._linearize(edges, terms, math.sqrt(MU), second_order)
    expected = normal._NormalEquations(n, 2, free).assemble_edges(
        lin.x, lin.y, lin.r, None, None if lin.haa is None else (lin.haa, lin.hbb))
    r, *ours = _planar_system(edges, terms, math.sqrt(MU), second_order,
                              normal._NormalEquations(n, 2, free))
    np.testing.assert_array_equal(r, lin.r)
    for got, want in zip(ours, expected, strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-13 * np.abs(want).max())


@pytest.mark.parametrize("closed", [False, True])
def test_damped_step_from_the_lower_band_view_is_the_dense_solve(closed):
    # The band's lower-storage view (what the damped step factorizes) holds the same
    # matrix as the upper band, and the step from it solves (A + lambda D) s = -g as a
    # dense solve does, as does the upper band's.
    from laptraj.solvers.arap.cyclic import normal_equations

    rng = np.random.default_rng(5)
    n, k = 11, 2
    system = normal_equations(n, k, np.ones(n, dtype=bool), closed)
    u, size = system.u, system.size
    dense = np.zeros((size, size))
    for dist in range(u + 1):
        values = rng.normal(size=size - dist)
        dense += np.diag(values, dist) + (np.diag(values, -dist) if dist else 0.0)
    dense += (2.0 * u + 2.0) * np.eye(size)  # diagonally dominant: positive definite
    for j in range(size):
        for i in range(max(0, j - u), j + 1):
            system.band[u + i - j, j] = dense[i, j]
    for j in range(size):
        for i in range(j, min(size, j + u + 1)):
            assert system.lower[i - j, j] == dense[i, j]
    damping = normal._Damping(size, k)
    damping.value, damping.weights = 0.3, rng.uniform(0.5, 2.0, size)
    grad = rng.normal(size=size)
    expected = np.linalg.solve(dense + damping.value * np.diag(damping.weights), -grad)
    for lower in (system.lower, None):
        step, predicted = normal._damped_step(system.band, grad, damping, u, system.work,
                                              lower)
        np.testing.assert_allclose(step, expected, rtol=1e-12, atol=1e-12)
        assert predicted == pytest.approx(
            -grad @ expected + damping.value * expected @ (damping.weights * expected),
            rel=1e-12)
