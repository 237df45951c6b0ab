"""``laptraj edit``: move constrained samples, keep the trajectory's shape."""

from __future__ import annotations

from typing import Any

import click

from laptraj.constraints import empty, read_constraints, resolve
from laptraj.errors import ConstraintError
from laptraj.io.registry import Loaded, Output
from laptraj.pipeline import (
    build_pipeline,
    check_supported,
    parse_stage_list,
    read_config,
    result_trajectory,
    run_pipeline,
    timed_output,
)

from .common import (
    check_not_same,
    check_report_path,
    command_errors,
    emit_reports,
    open_text,
    orientation_option,
    pose_options,
    report_options,
    source_name,
)
from .ioopts import input_format_options, read_input, write_output
from .stageopts import stage_options, stage_overrides, stages_option


def load_inputs(trajectory_path: str, constraints_path: str | None, fmt: str | None,
                orientation: str | None = None, normalize: bool = False):
    """Read a trajectory and its constraints (resolved against it).

    ``orientation`` and ``normalize`` are the ``--orientation`` and
    ``--normalize`` options (see :func:`cli.common.pose_options`).
    """
    loaded, resolved = load_loaded(trajectory_path, constraints_path, fmt,
                                   orientation=orientation, normalize=normalize)
    return loaded.trajectory, resolved


def load_loaded(trajectory_path: str, constraints_path: str | None, fmt: str | None,
                topic: str | None = None, columns: tuple[str, ...] | None = None,
                orientation: str | None = None, normalize: bool = False):
    """Read a trajectory (any registered format) and its constraints (resolved against it).

    Returns the :class:`~laptraj.io.registry.Loaded` trajectory (with its
    format and what writing it back needs) and the resolved constraints.
    """
    loaded = read_input(trajectory_path, fmt, topic, columns,
                        orientation=orientation_option(orientation), normalize=normalize)
    trajectory = loaded.trajectory
    if constraints_path is None:
        cset = empty()
    else:
        cfmt = "csv" if constraints_path.lower().endswith(".csv") else "yaml"
        with open_text(constraints_path) as stream:
            cset = read_constraints(stream, source_name(constraints_path), cfmt)
    return loaded, resolve(cset, trajectory)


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
        if str(exc).startswith(f"{where}:"):
            raise
        raise ConstraintError(f"{where}: {exc}") from None


def result_output(state, loaded: Loaded) -> Output:
    """What to write: the timed trajectory if the pipeline retimed, else the edited one."""
    trajectory = loaded.trajectory
    if state.timed is not None:
        return timed_output(state, trajectory, loaded.context)
    return Output.of_trajectory(result_trajectory(state, trajectory), loaded.context)


def write_result(output: str | None, state, loaded: Loaded, fmt: str | None,
                 precision: int | None) -> None:
    """Write the edited (or timed) trajectory.

    ``fmt`` None means: from the output's extension, else the input's format.
    """
    write_output(output, result_output(state, loaded), fmt, loaded.format, precision)


@click.command()
@click.argument("trajectory", metavar="TRAJECTORY")
@click.option("-c", "--constraints", "constraints_path", metavar="FILE",
              help="Constraints file (YAML, or CSV with an 'index' column).")
@click.option("-o", "--output", metavar="FILE", default="-", show_default=True,
              help="Output file; '-' writes to stdout.")
@click.option("--config", "config_path", metavar="FILE",
              help="Pipeline file (YAML): stages and their parameters.")
@stages_option
@input_format_options
@click.option("--precision", type=click.IntRange(1, 17), metavar="P",
              help="Write numbers with P significant digits (default: shortest exact form).")
@pose_options
@report_options
@stage_options
@command_errors
def edit(trajectory: str, constraints_path: str | None, output: str, config_path: str | None,
         stages: str | None, fmt: str | None, out_fmt: str | None, topic: str | None,
         columns: tuple[str, ...] | None, precision: int | None, orientation: str | None,
         normalize: bool, report_path: str | None, verbose: bool, **kwargs: Any) -> None:
    """Move constrained samples of TRAJECTORY and keep the rest of its shape.

    TRAJECTORY is a file in any format listed under --format ('-' for stdin). The constraints file
    says which samples go where; the stages (default align,laplace,arap) do the
    edit. Example:

        laptraj edit demo.csv -c demo.constraints.yaml -o edited.csv
    """
    overrides = stage_overrides(kwargs)
    check_not_same(output, trajectory, constraints_path, config_path)
    check_report_path(report_path, trajectory, constraints_path, config_path, output)
    pipeline = load_pipeline(config_path, stages, overrides)
    loaded, resolved = load_loaded(trajectory, constraints_path, fmt, topic, columns,
                                   orientation, normalize)
    state = run_constrained(pipeline, loaded.trajectory, resolved, trajectory, constraints_path)
    write_result(output, state, loaded, out_fmt, precision)
    emit_reports(report_path, verbose, state.reports, input=source_name(trajectory),
                 constraints=constraints_path and source_name(constraints_path),
                 output=source_name(output))
