"""The ``retime`` stage: time-parameterize the edited path (last in the pipeline).

It sets :attr:`EditState.timed` to a
:class:`~laptraj.retime.TimedTrajectory`, which is written instead of the
points; see :func:`laptraj.retime.retime` for the methods and parameters.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from laptraj.retime import METHODS, retime
from laptraj.stages.base import EditState, Param, Stage


def run(state: EditState, params: Mapping[str, Any]) -> EditState:
    """Retime ``state.points`` (with ``state.times`` as knot times, if any)."""
    params = {**STAGE.defaults(), **params}
    timed = retime(
        state.points,
        state.times,
        method=params["method"],
        duration=params["duration"],
        dt=params["dt"],
        vmax=params["vmax"],
        amax=params["amax"],
        at_knots=params["at_knots"],
    )
    return state.replace(timed=timed)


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
            "or the shortest within --vmax/--amax)",
            minimum=0.0,
            exclusive_minimum=True,
            flag="--duration",
        ),
        Param(
            "dt",
            float,
            0.01,
            "output sampling period in seconds",
            minimum=0.0,
            exclusive_minimum=True,
            flag="--dt",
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
            "at_knots",
            bool,
            False,
            "sample the output at the input samples instead of every --dt",
            flag="--at-knots",
        ),
    ),
    help="Time-parameterize the path (quintic spline or time-optimal toppra); "
    "writes t, the coordinates, v_<name> and a_<name> columns.",
    needs_constraints=False,
)
