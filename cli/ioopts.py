"""Input and output options shared by the commands, and reading and writing through them.

The command-line side of :mod:`laptraj.job`: paths (``-`` is stdin or
stdout), the options' values, and messages that name the files.
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Callable
from typing import Any

import click
import numpy as np

from laptraj import job
from laptraj.constraints import Resolved, empty, resolve
from laptraj.errors import ConstraintError, InputError, LaptrajError
from laptraj.io import registry
from laptraj.io.registry import Loaded, Output
from laptraj.pipeline import build_pipeline, read_config, run_pipeline
from laptraj.stages.align import Similarity

from .common import STDIO, emit, name_options, open_text, source_name
from .stageopts import check_effective


def _format_list() -> str:
    return "; ".join(f"{f.name}: {f.description}" for f in registry.FORMATS.values())


def _columns(ctx: click.Context, param: click.Parameter, value: str | None):
    if value is None:
        return None
    names = tuple(v.strip() for v in value.split(","))
    if not all(names):
        raise click.BadParameter("expected column names separated by commas")
    if len(set(names)) != len(names):
        raise click.BadParameter("a column is named twice")
    return names


def input_format_options(func: Callable[..., Any]) -> Callable[..., Any]:
    """``--format``, ``--output-format``, ``--topic`` and ``--columns``."""
    choice = click.Choice(registry.names())
    options = [
        click.option("--format", "fmt", type=choice,
                     help="Input format (default: from the content and the extension; "
                          f"CSV for unrecognised stdin). Formats: {_format_list()}."),
        click.option("--output-format", "out_fmt", type=choice,
                     help="Output format (default: from the output's extension, else the "
                          "input's)."),
        click.option("--topic", metavar="TOPIC",
                     help="Bag topic to read (default: the bag's only trajectory topic)."),
        click.option("--columns", "columns", metavar="LIST", callback=_columns,
                     help="Comma-separated column names: for .npy the names of the array's "
                          "columns (default x0, x1, ...); for Parquet the columns to edit "
                          "(the others are carried through unchanged)."),
    ]
    for option in reversed(options):
        func = option(func)
    return func


def precision_option(func: Callable[..., Any]) -> Callable[..., Any]:
    """``--precision P``: significant digits of the written numbers."""
    return click.option(
        "--precision", type=click.IntRange(1, 17), metavar="P",
        help="Write numbers with P significant digits (default: shortest exact form).")(func)


def read_input(path: str, fmt: str | None, topic: str | None = None,
               columns: tuple[str, ...] | None = None, orientation: Any = None,
               normalize: bool = False) -> Loaded:
    """Read a trajectory file in any registered format (detected unless ``fmt`` is given)."""
    options = job.read_options(None if path == STDIO else path, topic=topic, columns=columns,
                               orientation=orientation, normalize=normalize)
    if path != STDIO:
        return job.read_trajectory_file(path, path, fmt, options)
    return registry.load(sys.stdin.buffer, source_name(path), fmt, options)


def write_output(output: str | None, result: Output, fmt: str | None, input_format: str,
                 precision: int | None) -> None:
    """Write a result in the format ``fmt``, else the output's suffix's, else the input's."""
    chosen = registry.output_format(output, fmt, input_format)
    if chosen.name != input_format:
        result = dataclasses.replace(result, context=None)
    if chosen.path_writer is not None:
        if not output or output == STDIO:
            raise InputError(f"the {chosen.name} format is written to a path: give -o PATH")
        module = chosen.load_module()
        getattr(module, chosen.path_writer)(output, result, precision)
        return
    if chosen.binary and (not output or output == STDIO) and sys.stdout.isatty():
        raise InputError(f"the {chosen.name} format is binary: give an output file (-o FILE)")
    chosen.load_module()
    emit(output, lambda stream: chosen.write(stream, result, precision), binary=True)


def read_config_file(config_path: str | None) -> dict[str, Any] | None:
    """The pipeline file's contents (stages and their parameters), or None."""
    if config_path is None:
        return None
    with open_text(config_path) as stream:
        return read_config(stream, source_name(config_path))


def load_pipeline(config_path: str | None, stages: str | None, overrides: dict[str, Any]):
    """Build the pipeline from a config file, a stage list and flag overrides.

    A flag that has no effect in the pipeline's mode is a usage error.
    """
    config = read_config_file(config_path)
    pipeline = job.build(config, stages, overrides)
    check_effective(pipeline, overrides)
    name_options(config, overrides)
    return pipeline


def load_loaded(trajectory_path: str, constraints_path: str | None, fmt: str | None,
                topic: str | None = None, columns: tuple[str, ...] | None = None,
                orientation: str | None = None, normalize: bool = False,
                hold: tuple | None = None) -> tuple[Loaded, Resolved]:
    """Read a trajectory (any registered format) and its constraints (resolved against it).

    Returns the :class:`~laptraj.io.registry.Loaded` trajectory (with its
    format and what writing it back needs) and the resolved constraints.
    ``orientation`` and ``normalize`` are the ``--orientation`` and
    ``--normalize`` options (see :func:`cli.common.pose_options`).
    """
    loaded = read_input(trajectory_path, fmt, topic, columns,
                        orientation=orientation, normalize=normalize)
    if constraints_path is None:
        cset = empty()
    else:
        with open_text(constraints_path) as stream:
            cset = job.read_constraints_file(stream, source_name(constraints_path))
    if hold is not None:  # --hold-until: the hold kind's part, as the file would give it
        if "hold" in cset.parts:
            raise InputError(f"{cset.parts['hold'][2]}: give the hold in the constraints "
                             "file or as --hold-until, not both")
        cset = dataclasses.replace(cset, parts={**cset.parts, "hold": hold})
    return loaded, resolve(cset, loaded.trajectory)


def load_inputs(trajectory_path: str, constraints_path: str | None, fmt: str | None,
                orientation: str | None = None, normalize: bool = False):
    """:func:`load_loaded`, returning the trajectory itself and the resolved constraints."""
    loaded, resolved = load_loaded(trajectory_path, constraints_path, fmt,
                                   orientation=orientation, normalize=normalize)
    return loaded.trajectory, resolved


def write_result(output: str | None, state, loaded: Loaded, fmt: str | None,
                 precision: int | None) -> None:
    """Write the edited (or timed) trajectory (:func:`laptraj.job.result_output`).

    ``fmt`` None means: from the output's extension, else the input's format.
    """
    write_output(output, job.result_output(state, loaded), fmt, loaded.format, precision)


def load_reference(reference_path: str, constraints_path: str | None,
                   config: dict[str, Any] | None, align: bool):
    """Read the unedited reference and its constraints, and align it as ``edit`` does.

    The ``align`` stage runs with the same constraints (and the ``align``
    parameters of the pipeline file, if one is given), so the measures
    compare the result with the reference the edit started from.

    Returns
    -------
    trajectory : Trajectory
        The reference as read.
    resolved : Resolved
        The constraints, resolved against it.
    aligned : ndarray, shape (n, d)
        The aligned reference (the reference itself without constraints or
        with ``align=False``).
    """
    trajectory, resolved, aligned, _, _ = load_aligned(reference_path, constraints_path, config,
                                                       align)
    return trajectory, resolved, aligned


def load_aligned(reference_path: str, constraints_path: str | None,
                 config: dict[str, Any] | None, align: bool):
    """:func:`load_reference`, plus the aligned reference orientations (or None) and the
    alignment (a :class:`Similarity`, the identity when there was none)."""
    trajectory, resolved = load_inputs(reference_path, constraints_path, None)
    if not align or resolved.count == 0:
        return (trajectory, resolved, trajectory.points, trajectory.orientation,
                Similarity.identity(trajectory.d))
    try:
        state = run_pipeline(build_pipeline(config, stages=["align"]), trajectory, resolved,
                             check=False)
    except LaptrajError as exc:  # named as laptraj edit names it: constraints or trajectory
        where = source_name(constraints_path if isinstance(exc, ConstraintError)
                            and constraints_path else reference_path)
        if str(exc).startswith(f"{where}:"):
            raise
        exc.args = (f"{where}: {exc}",)
        raise exc.with_traceback(None) from None
    orientation = None if state.orientation is None else state.orientation.reference
    transform = Similarity.from_figures(state.reports[-1].figures, trajectory.d)
    return trajectory, resolved, state.reference, orientation, transform


def read_result(path: str, reference) -> tuple[np.ndarray, Any, Any, Any]:
    """Read an edited (possibly timed) trajectory with the reference's coordinates.

    Returns
    -------
    points : ndarray, shape (m, d)
    times : ndarray, shape (m,), or None
    velocities, accelerations : ndarray, shape (m, d), or None
        From ``v_*`` / ``a_*`` columns, when present.
    """
    from laptraj.metrics import split_timed_columns
    from laptraj.pose_timing import ANGULAR_COLUMNS

    trajectory = read_input(path, None).trajectory
    columns, table = trajectory.coordinate_columns, trajectory.points
    if reference.orientation is not None:  # a timed pose result's angular rate columns
        keep = [j for j, c in enumerate(columns) if c not in ANGULAR_COLUMNS]
        columns, table = tuple(columns[j] for j in keep), table[:, keep]
    points, velocities, accelerations = split_timed_columns(
        columns, table, reference.coordinate_columns, source_name(path))
    return points, trajectory.times, velocities, accelerations
