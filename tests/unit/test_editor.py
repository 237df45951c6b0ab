"""laptraj.Editor (set up once, solve many) and holds on an executed prefix."""

from __future__ import annotations

import numpy as np
import pytest

import laptraj
from laptraj.editor import Editor
from laptraj.errors import ConstraintError, InputError
from laptraj.solvers.arap import arap_cost
from tests.lasa import lasa_demo


def _curve(n=60, d=2, seed=0):
    rng = np.random.default_rng(seed)
    s = np.linspace(0, 1, n)
    cols = [10 * s, 3 * np.sin(3 * s)] + [np.cos(2 * s + j) for j in range(d - 2)]
    return np.column_stack(cols[:d]) + 0.01 * rng.normal(size=(n, d))


def _rel(a, b, base):
    return np.abs(a - b).max() / max(np.abs(b - base).max(), 1e-300)


@pytest.mark.parametrize("params", [
    {},
    {"laplace": {"hard": False, "omega": 3.0}},
    {"laplace": {"weights": "scale"}},
    {"laplace": {"ends": "free"}},
    {"align": {"scale": False}},
    {"align": {"rotation": False}},
])
@pytest.mark.parametrize("d", [2, 3])
def test_editor_matches_edit_align_laplace(params, d):
    p = _curve(d=d, seed=d)
    rng = np.random.default_rng(1)
    idx = [0, 25, -1]
    editor = Editor(p, idx, stages=("align", "laplace"), params=params)
    for _ in range(3):
        targets = p[idx] + rng.normal(size=(3, d))
        expected = laptraj.edit(p, idx, targets, stages=("align", "laplace"),
                                params=params).points
        assert _rel(editor.solve(targets), expected, p) < 1e-12


def test_editor_matches_edit_on_lasa_moving_goal():
    p, _ = lasa_demo("GShape", 0)
    idx = [0, -1]
    editor = Editor(p, idx, stages=("align", "laplace"))
    goal = p[-1].copy()
    for step in range(20):
        goal += [0.05, -0.02 * step]
        targets = np.array([p[0], goal])
        expected = laptraj.edit(p, idx, targets, stages=("align", "laplace")).points
        assert _rel(editor.solve(targets), expected, p) < 1e-12


def test_editor_arap_first_solve_is_edit_and_warm_start_is_no_worse():
    p, _ = lasa_demo("NShape", 2)
    p = p[::4]
    idx = [0, 120, -1]
    editor = Editor(p, idx)
    targets = p[idx] + [[0, 0], [2.0, -1.0], [1.0, 3.0]]
    first = editor.solve(targets)
    # The same start up to rounding of the alignment, so the same minimum.
    assert _rel(first, laptraj.edit(p, idx, targets).points, p) < 1e-8
    for step in range(1, 6):
        moved = targets + [[0, 0], [0.1 * step, 0.0], [0.0, 0.2 * step]]
        warm = editor.solve(moved)
        cold = laptraj.edit(p, idx, moved)
        reference = cold.reference
        np.testing.assert_array_equal(warm[editor.indices], moved)
        cost_warm, cost_cold = arap_cost(warm, reference), arap_cost(cold.points, reference)
        assert cost_warm <= cost_cold * (1 + 1e-9) + 1e-14
        # The same valley of eq 21 (it is flat: equal costs, not equal samples).
        assert _rel(warm, cold.points, p) < 1e-3
    # The goal jumps back and sideways: the predicted change of the ARAP
    # correction (a secant along the steady motion so far) does not carry on.
    for jump in ([[0, 0], [0.0, 0.0], [-3.0, 0.5]], [[0, 0], [0.3, 0.0], [0.0, 1.0]]):
        moved = targets + jump
        warm = editor.solve(moved)
        cold = laptraj.edit(p, idx, moved)
        np.testing.assert_array_equal(warm[editor.indices], moved)
        assert arap_cost(warm, cold.reference) <= \
            arap_cost(cold.points, cold.reference) * (1 + 1e-9) + 1e-14


def test_warm_descents_on_a_moving_goal_continue_the_damping(monkeypatch):
    # A replanning loop (the goal drifting a little every step): each warm
    # descent starts with the damping the last one ended with, so near the
    # last minimum the first step is close to the Newton step and a solve is
    # a step and its confirmation (a cold start's damping took 3-5 solves).
    from laptraj.solvers.arap import lm

    reports = []
    descend = lm._descend

    def counted(*args, **kwargs):
        result, report = descend(*args, **kwargs)
        reports.append(report)
        return result, report

    monkeypatch.setattr(lm, "_descend", counted)
    p, _ = lasa_demo("GShape", 0)
    idx = [0, 600, -1]
    start, via = p[0], p[600] + [0.0, -3.0]
    editor = Editor(p, idx)
    for step in range(1, 31):
        goal = p[-1] + [0.002 * step, 0.5 * np.sin(step / 50.0)]
        plan = editor.solve([start, via, goal])
    assert len(reports) == 29 and all(r.converged for r in reports)
    counts = [r.iterations for r in reports[1:]]
    assert max(counts) <= 3 and np.mean(counts) <= 2.2, counts
    cold = laptraj.edit(p, idx, [start, via, goal])
    assert arap_cost(plan, cold.reference) <= \
        arap_cost(cold.points, cold.reference) * (1 + 1e-9) + 1e-14


def test_an_uncommitted_solve_leaves_the_warm_start_alone():
    p, _ = lasa_demo("NShape", 2)
    p = p[::4]
    idx = [0, 120, -1]
    targets = p[idx] + [[0, 0], [2.0, -1.0], [1.0, 3.0]]
    far = targets + [[0, 0], [3.0, 2.0], [-4.0, 1.0]]
    moved = targets + [[0, 0], [0.2, 0.0], [0.0, 0.3]]
    delivered, skipped = Editor(p, idx), Editor(p, idx)
    delivered.solve(targets)
    skipped.solve(targets)
    before = skipped.last_reference.copy()
    undelivered = skipped.solve(far, commit=False)  # a plan that never reached the robot
    assert np.abs(undelivered - delivered.solve(targets, commit=False)).max() > 0.1
    np.testing.assert_array_equal(skipped.last_reference, before)
    # The next solve warm-starts from the last committed plan, bit for bit as if the
    # undelivered one had never been made.
    np.testing.assert_array_equal(skipped.solve(moved), delivered.solve(moved))
    # Committing makes it current: then the two editors' histories differ.
    skipped.solve(far, commit=False)
    skipped.commit()
    delivered.solve(far)
    np.testing.assert_array_equal(skipped.solve(moved), delivered.solve(moved))
    np.testing.assert_array_equal(skipped.last_reference, delivered.last_reference)


def test_session_warm_starts_from_the_delivered_plan():
    from laptraj.replan import Session

    p, _ = lasa_demo("NShape", 2)
    p = p[::4]
    idx = [0, 120, len(p) - 1]
    targets = p[idx] + [[0, 0], [2.0, -1.0], [1.0, 3.0]]
    stages = ("align", "laplace", "arap")
    a, b = (Session(p, idx, targets, stages=stages) for _ in range(2))
    a.update({"targets": {"-1": [float(targets[2, 0]) + 0.3, float(targets[2, 1])]}})
    b.update({"targets": {"-1": [float(targets[2, 0]) + 0.3, float(targets[2, 1])]}})
    b.update({"targets": {"-1": [-5.0, 9.0]}}, commit=False)  # never delivered
    step = {"targets": {"120": [float(targets[1, 0]), float(targets[1, 1]) + 0.4]}}
    np.testing.assert_array_equal(b.update(step), a.update(step))


def test_with_indices_is_a_new_factorisation():
    p = _curve()
    editor = Editor(p, [0, -1], stages=("align", "laplace"))
    other = editor.with_indices([0, 30, -1])
    targets = p[[0, 30, -1]] + 0.5
    expected = laptraj.edit(p, [0, 30, -1], targets, stages=("align", "laplace")).points
    assert _rel(other.solve(targets), expected, p) < 1e-12


def _hold_oracle(p, hold, idx, targets):
    """Dense least squares for eq 14 with samples 0..hold+2 fixed (independent)."""
    n = len(p)
    lap = np.eye(n)
    for i in range(1, n - 1):
        lap[i, i - 1] = lap[i, i + 1] = -0.5
    lap[0, 1] = lap[-1, -2] = -1.0
    fixed = dict.fromkeys(range(hold + 3))
    for i in fixed:
        fixed[i] = p[i]
    for i, t in zip(idx, targets, strict=True):
        fixed[i] = t
    known = np.array(sorted(fixed))
    free = np.setdiff1d(np.arange(n), known)
    values = np.array([fixed[i] for i in known])
    rhs = lap @ p - lap[:, known] @ values
    sol = np.linalg.lstsq(lap[:, free], rhs, rcond=None)[0]
    out = np.empty_like(p)
    out[known], out[free] = values, sol
    return out


def test_hold_keeps_prefix_bitwise_and_is_the_constrained_optimum():
    p = _curve(n=50)
    idx, targets = [35, 49], np.array([[6.0, 1.0], [11.0, 2.5]])
    for stages in (("align", "laplace"), ("align", "laplace", "arap")):
        editor = Editor(p, idx, stages=stages, hold_until=20)
        out = editor.solve(targets)
        np.testing.assert_array_equal(out[:23], p[:23])
        np.testing.assert_array_equal(out[idx], targets)
        # The differential coordinates (eq 2) of samples 20 and 21 are the recording's.
        delta = laptraj.differential_coordinates(out)
        np.testing.assert_array_equal(delta[20:22], laptraj.differential_coordinates(p)[20:22])
        if stages == ("align", "laplace"):
            assert _rel(out, _hold_oracle(p, 20, idx, targets), p) < 1e-10


def test_hold_in_the_pipeline_equals_editor():
    p = _curve(n=40)
    traj = laptraj.Trajectory(("x", "y"), p, None)
    from laptraj.constraints.spec import Constraint, ConstraintSet

    cset = ConstraintSet("c.yaml", (Constraint("c.yaml:1", index=-1, position=(11.0, 2.0)),),
                         parts={"hold": ("index", 10, "c.yaml:5: hold")})
    system = laptraj.resolve(cset, traj)
    assert "hold" in system.kinds and system.extra["hold"].pinned == 12
    pipeline = laptraj.build_pipeline(stages=["align", "laplace"])
    state = laptraj.run_pipeline(pipeline, traj, system)
    editor = Editor(p, [-1], stages=("align", "laplace"), hold_until=10)
    np.testing.assert_array_equal(state.points[:13], p[:13])
    assert _rel(state.points, editor.solve([[11.0, 2.0]]), p) < 1e-12
    assert state.reports[0].figures["skipped"].startswith("hold")


def test_hold_until_time_and_executed_positions():
    p = _curve(n=30)
    t = np.linspace(0, 2.9, 30)
    editor = Editor(p, [-1], stages=("laplace",), times=t, hold_until_time=1.05)
    assert editor.hold == 10  # t[10] = 1.0 <= 1.05 < t[11]
    plan = p + 0.25  # what was executed: an earlier plan
    held = Editor(p, [-1], stages=("laplace",), hold_until=5, executed=plan)
    out = held.solve([[12.0, 1.0]])
    np.testing.assert_array_equal(out[:8], plan[:8])


@pytest.mark.parametrize("kwargs, error, match", [
    ({"stages": ("align", "retime")}, InputError, "Editor runs the stages"),
    ({"stages": ("align",)}, InputError, "needs the laplace stage"),
    ({"stages": ("laplace", "align")}, InputError, "in the order"),
    ({"hold_until": 20}, ConstraintError, "sample 22 is constrained but the hold"),
    ({"hold_until": 3, "params": {"laplace": {"hard": False}}}, ConstraintError,
     "needs hard constraints"),
    ({"hold_until": 100}, ConstraintError, "out of range"),
    ({"hold_until_time": 1.0}, ConstraintError, "needs a time column"),
])
def test_editor_errors(kwargs, error, match):
    p = _curve(n=30)
    with pytest.raises(error, match=match):
        Editor(p, [22, -1], **kwargs)


def test_solve_checks_targets():
    editor = Editor(_curve(), [0, -1], stages=("laplace",))
    with pytest.raises(InputError, match=r"shape \(2, 2\)"):
        editor.solve(np.zeros((3, 2)))
    with pytest.raises(InputError, match="non-finite"):
        editor.solve([[0, 0], [np.nan, 1]])


def test_warm_solves_take_chord_steps_and_end_at_local_minima(monkeypatch):
    # On a replanning loop most warm solves take one chord step from the last
    # committed descent's factorization and end on its confirmation, without a
    # factorization of their own; each plan is still a local minimum of eq 21 to the
    # tolerance: a cold descent from it (its own systems and factorizations) gains
    # at most the tolerance.
    import math

    from laptraj.solvers.arap import lm
    from laptraj.solvers.arap.objective import _reference_terms

    factorizations = []
    damped_step = lm._damped_step

    def counted(*args, **kwargs):
        factorizations.append(1)
        return damped_step(*args, **kwargs)

    monkeypatch.setattr(lm, "_damped_step", counted)
    p, _ = lasa_demo("GShape", 0)
    idx = [0, 600, -1]
    start, via = p[0], p[600] + [0.0, -3.0]
    editor = Editor(p, idx)
    editor.solve([start, via, p[-1] + [0.002, 0.5 * np.sin(1 / 50.0)]])
    factorizations.clear()
    plans = []
    for step in range(2, 32):
        goal = p[-1] + [0.002 * step, 0.5 * np.sin(step / 50.0)]
        plans.append((editor.solve([start, via, goal]), editor.last_reference))
    assert len(factorizations) <= 15, len(factorizations)
    free = np.ones(len(p), dtype=bool)
    free[editor.indices] = False
    for plan, reference in plans[::6]:
        terms = _reference_terms(reference)
        _, report = lm._descend(plan, reference, terms, free, math.sqrt(0.1), 100, 1e-10)
        before = arap_cost(plan, reference)
        assert report.converged and before - report.cost <= 1e-9 * before
        cold = laptraj.edit(p, idx, [start, via, plan[-1]])
        assert before <= arap_cost(cold.points, cold.reference) * (1 + 1e-9) + 1e-14
