"""The ``retime`` stage: time-parameterize the edited path (last in the pipeline).

It sets :attr:`EditState.timed` to a
:class:`~laptraj.retime.TimedTrajectory`, which is written instead of the
points; see :func:`laptraj.retime.retime` for the methods and parameters.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from laptraj.errors import InputError
from laptraj.report import laptraj_warnings, recorded_warnings
from laptraj.stages.base import EditState, Param, Stage

if TYPE_CHECKING:
    from laptraj.retime import TimedTrajectory

#: The choices of :func:`laptraj.retime.retime` (its ``METHODS`` and ``BOUNDARIES``),
#: named here so that registering the stage does not import the timing code.
METHODS = ("quintic", "toppra")
BOUNDARIES = ("rest", "recorded")


def run(state: EditState, params: Mapping[str, Any]) -> EditState:
    """Retime ``state.points`` (with ``state.times`` as knot times, if any).

    ``params`` holds every parameter of the stage, as :func:`laptraj.build_pipeline`
    merges them (defaults, the pipeline file, the command line).
    """
    from laptraj.retime import LimitRepairWarning, retime

    settings = {key: params[key] for key in ("method", "duration", "dt", "vmax", "amax",
                                             "at_knots", "boundary")}
    if state.orientation is None and (params["wmax"] is not None
                                      or params["alphamax"] is not None):
        raise InputError("--wmax/--alphamax limit the orientation, but the trajectory has "
                         "no orientation columns")
    timed: Any
    closed = state.system is not None and state.system.closed
    with recorded_warnings() as caught:
        hold = state.system.extra.get("hold") if state.system is not None else None
        if closed:
            if state.orientation is not None:
                raise InputError("a closed path (closed: true) with orientation columns is not "
                                 "retimed periodically; retime the positions only, or leave "
                                 "out closed: true")
            timed = retime(state.points, state.times, **settings, closed=True,
                           hold_until=None if hold is None else hold.until)
        elif hold is not None:
            if state.orientation is not None:
                raise InputError("a hold is not supported on a pose trajectory")
            timed = retime(state.points, state.times, **settings, hold_until=hold.until,
                           recorded=state.original)
        elif state.orientation is None:
            timed = retime(state.points, state.times, **settings)
        else:
            from laptraj.pose_timing import retime_pose

            timed = retime_pose(state.points, state.orientation.current, state.times,
                                **settings, wmax=params["wmax"], alphamax=params["alphamax"])
    figures = timing_figures(timed, params["vmax"], params["amax"])
    if state.orientation is not None:
        from laptraj.pose_timing import angular_figures

        figures.update(angular_figures(timed, params["wmax"], params["alphamax"]))
    system = state.system
    if system is not None and (system.obstacles or system.bounds is not None):
        figures.update(_check_timed(system, timed.positions))
    figures["method"] = params["method"]
    figures["repairs"] = list(laptraj_warnings(caught, LimitRepairWarning))
    return state.replace(timed=timed, figures=figures)


def _check_timed(system, positions) -> dict:
    """The timed samples (and segments between them) against obstacles and bounds.

    A spline between the path's samples can cut a corner into an obstacle;
    the timed motion is refused rather than written.
    """
    import dataclasses

    from laptraj.constraints.check import constraint_metrics, worst
    from laptraj.errors import ConstraintError

    path_wide = dataclasses.replace(system, balls=(), regions=(), directions=())
    for v in worst(path_wide, positions).values():
        if v.amount > v.slack:
            what = v.what.replace("segment", "between timed samples") if v.kind == "obstacle" \
                else f"at timed sample {v.sample} {v.what}"
            raise ConstraintError(
                f"{v.where}: the timed motion {what}: the spline between the path's samples "
                "cuts into it; nothing was written (a denser path or a larger clearance helps)")
    return constraint_metrics(path_wide, positions)


def timing_figures(timed: TimedTrajectory, vmax, amax) -> dict:
    """Duration, samples, and peak velocity and acceleration per axis on the
    output samples, with each peak's ratio to its limit (``None`` without one)."""
    d = timed.positions.shape[1]
    figures: dict = {"duration": timed.duration, "samples": len(timed.t)}
    for name, values, limit in (("velocity", timed.velocities, vmax),
                                ("acceleration", timed.accelerations, amax)):
        peak = np.abs(values).max(axis=0)
        figures[f"peak_{name}"] = peak
        figures[f"{name}_limit"] = None if limit is None else np.broadcast_to(limit, d)
        figures[f"{name}_ratio"] = None if limit is None else float(np.max(peak / limit))
    return figures


STAGE = Stage(
    name="retime",
    run=run,
    params=(
        Param(
            "method",
            str,
            "quintic",
            "time parameterization: quintic spline through the samples, or "
            "time-optimal under --vmax/--amax (toppra)",
            choices=METHODS,
            flag="--retime",
        ),
        Param(
            "duration",
            float,
            None,
            "quintic: total duration in seconds (default: the time column's, "
            "or the shortest within --vmax/--amax), at most 1e100",
            minimum=0.0,
            exclusive_minimum=True,
            maximum=1e100,
            flag="--duration",
            applies_when=("method", ("quintic",)),
        ),
        Param(
            "dt",
            float,
            0.01,
            "output sampling period in seconds",
            minimum=0.0,
            exclusive_minimum=True,
            flag="--dt",
            applies_when=("at_knots", (False,)),
        ),
        Param(
            "vmax",
            "floats",
            None,
            "velocity limit: one value for all axes or one per axis",
            minimum=0.0,
            exclusive_minimum=True,
            flag="--vmax",
        ),
        Param(
            "amax",
            "floats",
            None,
            "acceleration limit: one value for all axes or one per axis",
            minimum=0.0,
            exclusive_minimum=True,
            flag="--amax",
        ),
        Param(
            "wmax",
            float,
            None,
            "pose trajectories: limit on the angular velocity |omega|, rad/s",
            minimum=0.0,
            exclusive_minimum=True,
            flag="--wmax",
        ),
        Param(
            "alphamax",
            float,
            None,
            "pose trajectories: limit on the angular acceleration |alpha|, rad/s^2",
            minimum=0.0,
            exclusive_minimum=True,
            flag="--alphamax",
        ),
        Param(
            "at_knots",
            bool,
            False,
            "sample the output at the input samples instead of every --dt",
            flag="--at-knots",
        ),
        Param(
            "boundary",
            str,
            "rest",
            "how the motion starts and ends: at rest (ramping from and to rest where "
            "the recording moves), or with the recording's own velocities",
            choices=BOUNDARIES,
            flag="--boundary",
        ),
    ),
    help="Time-parameterize the path (quintic spline or time-optimal toppra); "
    "writes t, the coordinates, v_<name> and a_<name> columns.",
    needs_constraints=False,
    # Timing moves nothing off the path's samples; a closed path gets one
    # periodic lap (quintic). The timed motion is checked against obstacles
    # and bounds (_check_timed).
    supports=frozenset({"position", "ball", "region", "direction", "bounds", "obstacle",
                        "orientation", "hold", "closed"}),
)
