"""``laptraj edit``: move constrained samples, keep the trajectory's shape."""

from __future__ import annotations

from typing import Any

import click

from laptraj import job

from .common import (
    Command,
    check_not_same,
    check_report_path,
    command_errors,
    hold_option,
    pose_options,
    report_options,
    reports_around,
    source_name,
)
from .ioopts import input_format_options, load_loaded, load_pipeline, precision_option, write_result
from .stageopts import config_option, stage_options, stage_overrides, stages_option


@click.command(cls=Command)
@click.argument("trajectory", metavar="TRAJECTORY")
@click.option("-c", "--constraints", "constraints_path", metavar="FILE",
              help="Constraints file (YAML, or CSV with an 'index' column).")
@click.option("-o", "--output", metavar="FILE", default="-", show_default=True,
              help="Output file; '-' writes to stdout.")
@config_option
@stages_option
@input_format_options
@precision_option
@pose_options
@hold_option
@report_options
@stage_options
@command_errors
def edit(trajectory: str, constraints_path: str | None, output: str, config_path: str | None,
         stages: str | None, fmt: str | None, out_fmt: str | None, topic: str | None,
         columns: tuple[str, ...] | None, precision: int | None, orientation: str | None,
         normalize: bool, hold: tuple | None, report_path: str | None, verbose: bool,
         **kwargs: Any) -> None:
    """Move constrained samples of TRAJECTORY and keep the rest of its shape.

    TRAJECTORY is a file in any format listed under --format ('-' for stdin). The constraints file
    says which samples go where; the stages (default align,laplace,arap) do the
    edit. On a pose trajectory (qx,qy,qz,qw columns, or --orientation), align
    turns the orientations with the positions, laplace (and shear) edit them
    to meet orientation constraints exactly; arap and smooth act on the
    positions and leave the orientations as laplace made them. Example:

        laptraj edit demo.csv -c demo.constraints.yaml -o edited.csv
    """
    overrides = stage_overrides(kwargs)
    check_not_same(output, trajectory, constraints_path, config_path)
    check_report_path(report_path, trajectory, constraints_path, config_path, output)
    pipeline = load_pipeline(config_path, stages, overrides)
    loaded, resolved = load_loaded(trajectory, constraints_path, fmt, topic, columns,
                                   orientation, normalize, hold)
    constraints_name = source_name(constraints_path) if constraints_path else None
    state = job.run(pipeline, loaded.trajectory, resolved, trajectory_name=source_name(trajectory),
                    constraints_name=constraints_name)
    with reports_around(report_path, verbose, state.reports, input=source_name(trajectory),
                        constraints=constraints_name, output=source_name(output)):
        write_result(output, state, loaded, out_fmt, precision)
