"""``laptraj retime``: give a path timing (quintic splines or TOPPRA)."""

from __future__ import annotations

import dataclasses
from typing import Any

import click

from laptraj import job
from laptraj.pipeline import build_pipeline
from laptraj.retime import BOUNDARIES, METHODS

from .common import (
    Command,
    check_not_same,
    check_report_path,
    command_errors,
    name_options,
    pose_options,
    report_options,
    reports_around,
    source_name,
)
from .ioopts import input_format_options, load_loaded, precision_option, write_result
from .stageopts import FloatList, check_effective, param_callback


@click.command(cls=Command)
@click.argument("path", metavar="PATH")
@click.option("-o", "--output", metavar="FILE", default="-", show_default=True,
              help="Output file; '-' writes to stdout.")
@click.option("--method", type=click.Choice(METHODS), default="quintic", show_default=True,
              help="quintic: fifth-order polynomials between samples; "
                   "toppra: time-optimal under --vmax and --amax.")
@click.option("--boundary", type=click.Choice(BOUNDARIES), default="rest", show_default=True,
              help="rest: start and end at rest, ramping from and to rest where the "
                   "recording moves at its ends; recorded: keep the recording's velocities "
                   "at both ends (from the time column, or, for quintic without one, from "
                   "evenly spaced sample times).")
@click.option("--duration", type=float, metavar="SECONDS",
              callback=param_callback("retime", "duration"),
              help="quintic: total duration (default: the time column's, or the shortest "
                   "that respects --vmax/--amax). Needed without a time column or limits.")
@click.option("--dt", type=float, metavar="SECONDS",  # None unless given (see --at-knots)
              callback=param_callback("retime", "dt"),
              help="Output sampling period.  [default: 0.01]")
@click.option("--vmax", type=FloatList(), callback=param_callback("retime", "vmax"),
              help="Velocity limit: one value, or one per axis.")
@click.option("--amax", type=FloatList(), callback=param_callback("retime", "amax"),
              help="Acceleration limit: one value, or one per axis.")
@click.option("--wmax", type=float, metavar="RAD_S", callback=param_callback("retime", "wmax"),
              help="Pose trajectories: limit on the angular velocity norm |omega| (rad/s).")
@click.option("--alphamax", type=float, metavar="RAD_S2",
              callback=param_callback("retime", "alphamax"),
              help="Pose trajectories: limit on the angular acceleration norm |alpha| "
                   "(rad/s^2).")
@click.option("--at-knots", is_flag=True, help="Write one row per input sample instead of "
                                               "every --dt.")
@click.option("--closed", is_flag=True,
              help="The path is a loop (its last sample connects back to the first): time one "
                   "periodic lap that ends at the first sample with the velocity and "
                   "acceleration it started with (quintic only).")
@input_format_options
@precision_option
@pose_options
@report_options
@command_errors
def retime(path: str, output: str, method: str, boundary: str, duration: float | None,
           dt: float | None, vmax: list[float] | None, amax: list[float] | None, wmax: float | None,
           alphamax: float | None, at_knots: bool, closed: bool,
           fmt: str | None, out_fmt: str | None, topic: str | None,
           columns: tuple[str, ...] | None, precision: int | None,
           orientation: str | None, normalize: bool,
           report_path: str | None, verbose: bool) -> None:
    """Time-parameterize the path in PATH so a robot can execute it.

    Writes columns t, the coordinates, then v_<name> (velocity) and
    a_<name> (acceleration) for every coordinate, sampled every --dt
    seconds. The output is checked against the limits it was given; a
    trajectory over a limit by more than 1% is slowed down uniformly (said
    on stderr). Examples:

        laptraj retime path.csv --method quintic --duration 4 --dt 0.01 -o timed.csv

        laptraj retime path.csv --method toppra --vmax 0.5 --amax 2 -o timed.csv

        laptraj retime demo.csv --boundary recorded --vmax 0.5 --amax 2 -o timed.csv

        laptraj retime loop.csv --closed --duration 4 -o lap.csv
    """
    check_not_same(output, path)
    check_report_path(report_path, path, output)
    params: dict[str, Any] = {"method": method, "at_knots": at_knots, "boundary": boundary}
    for key, value in (("dt", dt), ("duration", duration), ("vmax", vmax), ("amax", amax),
                       ("wmax", wmax), ("alphamax", alphamax)):
        if value is not None:
            params[key] = value
    pipeline = build_pipeline(stages=["retime"], overrides={"retime": params})
    check_effective(pipeline, {"retime": params}, flags={"method": "--method"})
    name_options(None, {"retime": params})
    loaded, resolved = load_loaded(path, None, fmt, topic, columns, orientation, normalize)
    if closed:  # as `closed: true` in a constraints file
        resolved = dataclasses.replace(resolved, closed=True, kinds=None)
    state = job.run(pipeline, loaded.trajectory, resolved, trajectory_name=source_name(path))
    with reports_around(report_path, verbose, state.reports, input=source_name(path),
                        output=source_name(output)):
        write_result(output, state, loaded, out_fmt, precision)
