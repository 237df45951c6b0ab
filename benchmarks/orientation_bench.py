"""The ``orientation`` section: pose edits (position + quaternion) against a CartesianDMP.

Problem: LASA shapes (demo 0, 1000 samples) lifted to 3-D pose paths by
``samples/make_pose_sample.py`` (tool frame following the path tangent, with
its recorded-like wobble), a new start pose (moved 2 cm, turned 10 degrees)
and a new goal pose (moved 5 cm, turned 50 degrees about the vertical).

Methods:

- ``laptraj``: ``align,laplace`` with position and orientation constraints
  at both ends (the exact optimum of the rotational objective);
- ``body-frame one step``: the tangent-space correction ``R_i exp(w_i)``
  with ``w`` interpolated linearly (what a one-step linearised solve gives);
  laptraj's positions;
- ``CartesianDMP``: movement_primitives' Cartesian DMP (50 weights per
  dimension) imitating the demonstration and run open loop with the new
  start and goal poses (a bench extra; the rows say so when it is missing).

Figures: the time of the edit (laptraj: the align,laplace pipeline in-process;
CartesianDMP: imitation and open-loop run), goal orientation error (rad) and
goal position error, orientation
shape deviation (angle of ``a_i^T a'_i``, ``a_i = R_i^T R_{i+1}``; RMS and
max), position shape deviation (RMS of the turning-angle change, eq 19,
invariant to the similarity alignment). The "even spread" row is the lower
bound for the orientation measure: the extra goal rotation divided by the
999 steps. Speed: the pose edit (align,laplace) in-process at n = 1000 and
n = 1e6, with the positions-only edit of the same run as the floor, and the
peak traced memory per sample at 1e5 and 1e6 (O(n)).
"""

from __future__ import annotations

import importlib.util
import math
import time
from pathlib import Path

import numpy as np

from benchmarks.common import Column, Section, check, peak_memory, ratio, time_group

NAME = "orientation"
TITLE = "orientation: pose edits (align,laplace) vs CartesianDMP, LASA shapes lifted to 3-D"
SHAPES = ("Sshape", "Angle", "GShape", "NShape")
GOAL_TURN = math.radians(50.0)
START_TURN = math.radians(10.0)
DMP_WEIGHTS = 50

COLUMNS = [
    Column.shared("case"),
    Column.shared("method"),
    Column("goal_rot_error", "goal rot. err [rad]", "sci"),
    Column("goal_pos_error", "goal pos. err [m]", "sci"),
    Column("ori_dev_rms", "orient. dev RMS", "sci"),
    Column("ori_dev_max", "orient. dev max", "sci"),
    Column("pos_dev_rms", "pos. angle dev RMS", "sci"),
    Column("time", "time", "time"),
    Column("memory_per_sample", "peak mem / sample [B]", "float"),
]


def _generator():
    path = Path(__file__).resolve().parent.parent / "samples" / "make_pose_sample.py"
    spec = importlib.util.spec_from_file_location("make_pose_sample", path)
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(module)
    return module


def pose_case(shape: str):
    """Positions (n, 3), quaternions (n, 4) and the new start and goal poses."""
    from laptraj import orientation as ori

    gen = _generator()
    pos, _ = gen.lasa_demo(shape, 0)
    points, q = gen.lift(pos)
    q = ori.make_continuous(q)
    start_q = ori.multiply(ori.exp([START_TURN, 0.0, 0.0]), q[0])
    goal_q = ori.multiply(ori.exp([0.0, 0.0, GOAL_TURN]), q[-1])
    start_p = points[0] + [0.02, 0.0, 0.0]
    goal_p = points[-1] + [0.04, -0.03, 0.0]
    return points, q, (start_p, start_q), (goal_p, goal_q)


def laptraj_edit(points, q, start, goal):
    """align,laplace on the pose trajectory; returns (positions, quaternions)."""
    state = _run_edit(points, q, start, goal)
    return state.points, state.orientation.current


def _pipeline_inputs(points, q, start, goal):
    from laptraj.constraints import System
    from laptraj.pipeline import build_pipeline
    from laptraj.trajectory import Trajectory

    n = len(points)
    traj = Trajectory(("x", "y", "z", "qx", "qy", "qz", "qw"), points, None, q,
                      ("qx", "qy", "qz", "qw"))
    extra = {"orientation": [(0, start[1], "start"), (n - 1, goal[1], "goal")]}
    system = System(np.array([0, n - 1]), np.array([start[0], goal[0]]), np.ones(2),
                    np.ones(2, dtype=bool), extra=extra)
    return build_pipeline(stages=["align", "laplace"]), traj, system


def _run_edit(points, q, start, goal):
    from laptraj.pipeline import run_pipeline

    return run_pipeline(*_pipeline_inputs(points, q, start, goal))


def body_frame_one_step(q, start_q, goal_q):
    """``R_i exp(w_i)``, ``w`` linear between the end corrections (no alignment)."""
    from laptraj import orientation as ori

    n = len(q)
    ends = np.array([0, n - 1])
    w_c = ori.log(ori.multiply(ori.conjugate(q[ends]), np.stack((start_q, goal_q))))
    w = np.stack([np.interp(np.arange(n), ends, w_c[:, j]) for j in range(3)], axis=1)
    return ori.multiply(q, ori.exp(w))


def dmp_edit(points, q, start, goal):
    """CartesianDMP imitation and open-loop run with new start and goal poses."""
    from movement_primitives.dmp import CartesianDMP

    n = len(points)
    duration = 1.0
    T = np.linspace(0.0, duration, n)
    dt = duration / (n - 1)
    wxyz = np.roll(q, 1, axis=1)
    dmp = CartesianDMP(execution_time=duration, dt=dt, n_weights_per_dim=DMP_WEIGHTS)
    dmp.imitate(T, np.hstack((points, wxyz)))
    dmp.configure(start_y=np.r_[start[0], np.roll(start[1], 1)],
                  goal_y=np.r_[goal[0], np.roll(goal[1], 1)])
    _, Y = dmp.open_loop()
    Y = Y[:n]
    if len(Y) < n:
        Y = np.vstack((Y, np.repeat(Y[-1:], n - len(Y), axis=0)))
    quat = np.roll(Y[:, 3:], -1, axis=1)
    return Y[:, :3], quat / np.linalg.norm(quat, axis=1, keepdims=True)


def _measures(points, q, result_p, result_q, goal) -> dict:
    from laptraj import orientation as ori
    from laptraj.solvers import arap as arap_module

    dev = ori.shape_deviation(q, result_q)
    theta = arap_module.angle_deviations(result_p, points)
    return {
        "goal_rot_error": float(ori.angle_between(result_q[-1], goal[1])),
        "goal_pos_error": float(np.linalg.norm(result_p[-1] - goal[0])),
        "ori_dev_rms": float(np.sqrt(np.mean(dev**2))),
        "ori_dev_max": float(dev.max()),
        "pos_dev_rms": float(np.sqrt(np.mean(theta**2))),
    }


def _dmp_available() -> str:
    try:
        import movement_primitives.dmp  # noqa: F401
    except ImportError as exc:
        return f"movement_primitives not installed ({exc}); pip install -e '.[bench]'"
    return ""


def big_case(n: int):
    """A pose path of n samples (a helix with a turning frame) and end poses."""
    from laptraj import orientation as ori

    s = np.linspace(0.0, 4 * np.pi, n)
    points = np.column_stack((np.cos(s), np.sin(s), 0.05 * s))
    q = ori.exp(np.column_stack((0.1 * np.sin(3 * s), 0.1 * np.cos(2 * s), s)))
    q = ori.make_continuous(q)
    start = (points[0] + [0.01, 0, 0], q[0])
    goal = (points[-1] + [0.05, 0.02, 0], ori.multiply(ori.exp([0, 0, GOAL_TURN]), q[-1]))
    return points, q, start, goal


def run(shapes=SHAPES, speed_sizes=(1_000, 100_000, 1_000_000), budget: float = 1.0) -> Section:
    """Run the section."""
    from laptraj.pipeline import run_pipeline
    from laptraj.trajectory import Trajectory

    section = Section(NAME, TITLE, columns=COLUMNS)
    dmp_missing = _dmp_available()
    if dmp_missing:
        section.notes.append(f"CartesianDMP rows left out: {dmp_missing}")
    ratios, pos_better, exact_goal, over_bound = [], [], [], []
    for shape in shapes:
        points, q, start, goal = pose_case(shape)
        lp, lq = laptraj_edit(points, q, start, goal)
        ours = _measures(points, q, lp, lq, goal)
        inputs = _pipeline_inputs(points, q, start, goal)
        ours["time"] = time_group({"edit": lambda inputs=inputs: run_pipeline(*inputs)},
                                  budget=0.2 * budget, min_repeats=5)["edit"].median
        section.rows.append({"case": shape, "method": "laptraj", **ours})
        body = body_frame_one_step(q, start[1], goal[1])
        section.rows.append({"case": shape, "method": "body-frame one step",
                             **_measures(points, q, lp, body, goal)})
        extra = float(np.max(ori_angles(start, goal, q)))
        bound = extra / (len(q) - 1)
        section.rows.append({"case": shape, "method": "even spread (bound)",
                             "ori_dev_rms": bound})
        over_bound.append(ours["ori_dev_rms"] / bound)
        exact_goal.append(ours["goal_rot_error"])
        if not dmp_missing:
            dp, dq = dmp_edit(points, q, start, goal)
            theirs = _measures(points, q, dp, dq, goal)
            # imitation and open-loop run: what it costs to adapt a demonstration
            theirs["time"] = time_group(
                {"dmp": lambda a=(points, q, start, goal): dmp_edit(*a)}, budget=0.0,
                min_repeats=3, warmup=False)["dmp"].median
            section.summary[f"dmp_over_laptraj_seconds_{shape}"] = theirs["time"] / ours["time"]
            section.rows.append({"case": shape, "method": f"CartesianDMP ({DMP_WEIGHTS} w)",
                                 **theirs})
            ratios.append(ratio(theirs["ori_dev_rms"], ours["ori_dev_rms"]))
            pos_better.append(ours["pos_dev_rms"] < theirs["pos_dev_rms"])
    section.targets.append(check("laptraj goal orientation error (rad), worst shape",
                                 max(exact_goal), 1e-12, op="<=", kind="sci"))
    # No edit that meets both end poses can go below the even spread (module docstring
    # of laptraj.orientation): the ratio to the DMP is capped by the DMP's own deviation.
    section.targets.append(check("laptraj / even-spread lower bound, orientation deviation RMS, "
                                 "worst shape", max(over_bound), 1.0 + 1e-9, op="<=",
                                 kind="ratio"))
    speed = [v for k, v in section.summary.items() if k.startswith("dmp_over_laptraj_seconds")]
    if speed:
        section.notes.append(f"CartesianDMP imitation + run takes {min(speed):.0f}x.."
                             f"{max(speed):.0f}x laptraj's pose edit time on these shapes")
    if ratios:
        section.targets.append(check("CartesianDMP / laptraj orientation deviation RMS, "
                                     "worst shape", min(ratios), 3.0, op=">=", kind="ratio"))
        section.notes.append(
            "laptraj's orientation deviation is the even-spread lower bound on every shape, so "
            "the CartesianDMP ratio is the DMP's deviation over that bound (no exact-goal edit "
            f"can raise it): worst {min(ratios):.2f}x")
        section.targets.append(check("shapes where laptraj's position deviation is lower",
                                     float(sum(pos_better)), float(len(pos_better)),
                                     op=">=", kind="float"))

    floor_1000 = None
    for n in speed_sizes:
        points, q, start, goal = big_case(n)
        inputs = _pipeline_inputs(points, q, start, goal)
        pipeline, _, system = inputs
        plain = Trajectory(("x", "y", "z"), points)  # the same edit without orientations
        t0 = time.perf_counter()
        state = run_pipeline(*inputs)
        first = time.perf_counter() - t0
        small = n <= 10_000
        # interleaved repetitions: the same load on the pose edit and its floor
        timings = time_group(
            {"pose": lambda inputs=inputs: run_pipeline(*inputs),
             "floor": lambda p=pipeline, t=plain, c=system: run_pipeline(p, t, c)},
            budget=budget if small else 0.0, min_repeats=20 if small else 2,
            max_repeats=500, warmup=False)
        timing, floor = timings["pose"], timings["floor"]
        memory = peak_memory(lambda inputs=inputs: run_pipeline(*inputs)) if n >= 100_000 \
            else None
        dev = _measures(points, q, state.points, state.orientation.current, goal)
        section.rows.append({"case": f"helix n={n}", "method": "laptraj pose edit",
                             **dev, "time": timing.median,
                             "memory_per_sample": None if memory is None else memory / n})
        section.rows.append({"case": f"helix n={n}", "method": "positions only (floor)",
                             "time": floor.median})
        section.summary[f"pose_edit_seconds_{n}"] = timing.median
        section.summary[f"positions_only_seconds_{n}"] = floor.median
        section.summary[f"first_call_seconds_{n}"] = first
        if memory is not None:
            section.summary[f"peak_bytes_per_sample_{n}"] = memory / n
        if n == 1_000:
            floor_1000 = floor.median
            section.targets.append(check("pose edit n = 1000, in-process", timing.median,
                                         2e-3, kind="time"))
        if n == 1_000_000:
            section.targets.append(check("pose edit n = 1e6", timing.median, 2.0, kind="time"))
    m5 = section.summary.get("peak_bytes_per_sample_100000")
    m6 = section.summary.get("peak_bytes_per_sample_1000000")
    if m5 and m6:
        section.targets.append(check("peak memory per sample, 1e6 / 1e5 (O(n))", m6 / m5, 1.2,
                                     kind="ratio"))
    if floor_1000:
        section.summary["pose_over_positions_1000"] = \
            section.summary["pose_edit_seconds_1000"] / floor_1000
    return section


def ori_angles(start, goal, q):
    """Angle between the start and goal corrections (the rotation to spread)."""
    from laptraj import orientation as ori

    d0 = ori.multiply(start[1], ori.conjugate(q[0]))
    d1 = ori.multiply(goal[1], ori.conjugate(q[-1]))
    return ori.angle_between(d0, d1)
