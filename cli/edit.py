"""``laptraj edit``: move constrained samples, keep the trajectory's shape."""

from __future__ import annotations

from typing import Any

import click

from laptraj.constraints import empty, read_constraints, resolve
from laptraj.errors import ConstraintError
from laptraj.io import format_from_name, read_trajectory, write_table, write_trajectory
from laptraj.io.formats import FORMATS
from laptraj.pipeline import (
    build_pipeline,
    check_supported,
    parse_stage_list,
    read_config,
    result_trajectory,
    run_pipeline,
)

from .common import (
    check_not_same,
    check_report_path,
    command_errors,
    emit,
    emit_reports,
    open_text,
    orientation_option,
    pose_options,
    report_options,
    source_name,
)
from .stageopts import stage_options, stage_overrides, stages_option


def load_inputs(trajectory_path: str, constraints_path: str | None, fmt: str | None,
                orientation: str | None = None, normalize: bool = False):
    """Read a trajectory and its constraints (resolved against it).

    ``orientation`` and ``normalize`` are the ``--orientation`` and
    ``--normalize`` options (see :func:`cli.common.pose_options`).
    """
    tfmt = format_from_name(trajectory_path, fmt)
    layout = orientation_option(orientation)
    with open_text(trajectory_path) as stream:
        trajectory = read_trajectory(stream, source_name(trajectory_path), tfmt,
                                     orientation=layout, normalize=normalize)
    if constraints_path is None:
        cset = empty()
    else:
        cfmt = "csv" if constraints_path.lower().endswith(".csv") else "yaml"
        with open_text(constraints_path) as stream:
            cset = read_constraints(stream, source_name(constraints_path), cfmt)
    return trajectory, resolve(cset, trajectory)


def load_pipeline(config_path: str | None, stages: str | None, overrides: dict[str, Any]):
    """Build the pipeline from a config file, a stage list and flag overrides."""
    config = None
    if config_path is not None:
        with open_text(config_path) as stream:
            config = read_config(stream, source_name(config_path))
    names = parse_stage_list(stages) if stages else None
    # --retime METHOD adds the time-parameterization stage at the end.
    append = "retime" if "method" in overrides.get("retime", {}) else None
    return build_pipeline(config, stages=names, overrides=overrides, append=append)


def run_constrained(pipeline, trajectory, resolved, trajectory_path: str,
                    constraints_path: str | None):
    """Run the pipeline; constraint errors name the constraints file."""
    needs = [stage.name for stage, _ in pipeline.steps if stage.needs_constraints]
    if needs and resolved.count == 0:
        if constraints_path is None:
            raise ConstraintError(f"{source_name(trajectory_path)}: no constraints given; "
                                  f"stage {needs[0]!r} needs some (-c FILE)")
        raise ConstraintError(f"{source_name(constraints_path)}: no constraints; "
                              f"stage {needs[0]!r} needs at least one")
    check_supported(pipeline, resolved)
    try:
        return run_pipeline(pipeline, trajectory, resolved)
    except ConstraintError as exc:
        where = source_name(constraints_path) if constraints_path else "constraints"
        raise ConstraintError(f"{where}: {exc}") from None


def write_result(output: str | None, state, trajectory, fmt: str | None, precision: int | None,
                 input_fmt: str = "csv") -> None:
    """Write the edited (or timed) trajectory.

    ``fmt`` None means: from the output's extension, else the input's format.
    """
    if fmt is None:
        fmt = format_from_name(output) if output not in ("-", None) else input_fmt
    if state.timed is not None:
        header, table = state.timed.columns(list(trajectory.coordinate_columns))
        emit(output, lambda s: write_table(s, header, table, fmt, precision, times_key="t"))
    else:
        result = result_trajectory(state, trajectory)
        emit(output, lambda s: write_trajectory(s, result, fmt, precision))


@click.command()
@click.argument("trajectory", metavar="TRAJECTORY")
@click.option("-c", "--constraints", "constraints_path", metavar="FILE",
              help="Constraints file (YAML, or CSV with an 'index' column).")
@click.option("-o", "--output", metavar="FILE", default="-", show_default=True,
              help="Output file; '-' writes to stdout.")
@click.option("--config", "config_path", metavar="FILE",
              help="Pipeline file (YAML): stages and their parameters.")
@stages_option
@click.option("--format", "fmt", type=click.Choice(FORMATS),
              help="Input format (default: from the extension; CSV for stdin).")
@click.option("--output-format", "out_fmt", type=click.Choice(FORMATS),
              help="Output format (default: from the output's extension, else the input's).")
@click.option("--precision", type=click.IntRange(1, 17), metavar="P",
              help="Write numbers with P significant digits (default: shortest exact form).")
@pose_options
@report_options
@stage_options
@command_errors
def edit(trajectory: str, constraints_path: str | None, output: str, config_path: str | None,
         stages: str | None, fmt: str | None, out_fmt: str | None, precision: int | None,
         orientation: str | None, normalize: bool, report_path: str | None, verbose: bool,
         **kwargs: Any) -> None:
    """Move constrained samples of TRAJECTORY and keep the rest of its shape.

    TRAJECTORY is a CSV or YAML file ('-' for stdin). The constraints file
    says which samples go where; the stages (default align,laplace,arap) do the
    edit. Example:

        laptraj edit demo.csv -c demo.constraints.yaml -o edited.csv
    """
    overrides = stage_overrides(kwargs)
    check_not_same(output, trajectory, constraints_path, config_path)
    check_report_path(report_path, trajectory, constraints_path, config_path, output)
    pipeline = load_pipeline(config_path, stages, overrides)
    traj, resolved = load_inputs(trajectory, constraints_path, fmt, orientation, normalize)
    state = run_constrained(pipeline, traj, resolved, trajectory, constraints_path)
    write_result(output, state, traj, out_fmt, precision, format_from_name(trajectory, fmt))
    emit_reports(report_path, verbose, state.reports, input=source_name(trajectory),
                 constraints=constraints_path and source_name(constraints_path),
                 output=source_name(output))
