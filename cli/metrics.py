"""``laptraj metrics``: how far an edited trajectory is from its reference."""

from __future__ import annotations

import json
from typing import IO, Any

import click
import numpy as np

from laptraj.constraints.check import constraint_metrics
from laptraj.constraints.system import GEOMETRIC_KINDS
from laptraj.errors import InputError
from laptraj.metrics import METRIC_KEYS, ORIGINAL_KEYS, compute_metrics
from laptraj.pipeline import build_pipeline

from .common import (
    Command,
    check_named_scale,
    check_not_same,
    command_errors,
    emit,
    format_value,
    source_name,
)
from .ioopts import load_aligned, read_config_file, read_input, read_result
from .stageopts import param_callback


def pose_metrics(path: str, reference_q, resolved) -> dict[str, Any]:
    """Orientation measures of a pose result against the aligned reference orientations."""
    from laptraj.orientation import (
        conjugate,
        log,
        multiply,
        orientation_constraints,
        orientation_metrics,
    )

    result = read_input(path, None).trajectory
    if result.orientation is None:
        raise InputError(f"{source_name(path)}: the reference has orientation columns, "
                         "the result has none (qx, qy, qz, qw)")
    from laptraj.pose_timing import ANGULAR_COLUMNS

    values = orientation_metrics(reference_q, result.orientation,
                                 *orientation_constraints(resolved))
    if result.times is not None:
        columns = result.coordinate_columns
        if all(c in columns for c in ANGULAR_COLUMNS[:3]):
            w = result.points[:, [columns.index(c) for c in ANGULAR_COLUMNS[:3]]]
            values["derivatives_angular"] = "columns"
        else:  # finite differences of the quaternions
            q, t = result.orientation, result.times
            w = log(multiply(q[1:], conjugate(q[:-1]))) / np.diff(t)[:, None]
            values["derivatives_angular"] = "finite-differences"
        values["peak_angular_velocity"] = float(np.linalg.norm(w, axis=1).max())
    return values


def laplacian_weights(config: dict[str, Any] | None) -> str:
    """The ``laplace.weights`` of a pipeline file (default ``uniform``)."""
    params = build_pipeline(config, stages=["laplace"]).steps[0][1]
    return params["weights"]


def write_metrics_table(stream: IO[str], metrics: dict[str, Any]) -> None:
    """Two aligned columns: metric name and value."""
    width = max(len(k) for k in metrics)
    stream.write(f"{'metric':<{width}}  value\n")
    for key, value in metrics.items():
        stream.write(f"{key:<{width}}  {format_value(value)}\n")


def write_metrics_json(stream: IO[str], metrics: dict[str, Any]) -> None:
    """Strict JSON (no NaN or Infinity), keys in the documented order."""
    stream.write(json.dumps(metrics, indent=2, allow_nan=False) + "\n")


def check_finite(values: dict[str, Any], name: str) -> None:
    """Refuse a metric that overflowed (an obstacle near 1e308: its distance squared), in
    one error naming the file it comes from, rather than print ``inf`` or fail in JSON."""
    for key, value in values.items():
        numbers = value if isinstance(value, list) else [value]
        if any(isinstance(v, float) and not np.isfinite(v) for v in numbers):
            raise InputError(f"{name}: {key} is not finite: the coordinates, targets or "
                             "obstacles are too large to measure; measuring accepts "
                             "coordinates within +-1e+100: rescale the units")


_KEYS_HELP = ", ".join(k for k in METRIC_KEYS if k not in ("duration", "derivatives"))


@click.command(cls=Command)
@click.argument("reference", metavar="REFERENCE")
@click.argument("result", metavar="RESULT")
@click.option("-c", "--constraints", "constraints_path", metavar="FILE",
              help="The constraints file the edit used (YAML, or CSV with an 'index' column).")
@click.option("--mu", type=float, default=0.1, show_default=True,
              callback=param_callback("arap", "mu"),
              help="Weight of the length terms in the relaxed-ARAP cost (eq 21).")
@click.option("--format", "out_format", type=click.Choice(["table", "json"]), default="table",
              show_default=True, help="Output: an aligned table or strict JSON.")
@click.option("-o", "--output", metavar="FILE", default="-", show_default=True,
              help="Output file; '-' writes to stdout.")
@click.option("--config", "config_path", metavar="FILE",
              help="The pipeline file the edit used: its align and laplace.weights "
                   "parameters are used.")
@click.option("--align/--no-align", default=True, show_default=True,
              help="Align the reference with the constraints before comparing "
                   "(--no-align: REFERENCE is used as it is).")
@command_errors
def metrics(reference: str, result: str, constraints_path: str | None, mu: float,
            out_format: str, output: str, config_path: str | None, align: bool) -> None:
    """Measure how far RESULT is from REFERENCE, sample by sample.

    REFERENCE is the unedited input and RESULT the edited trajectory (same
    coordinates; extra v_* and a_* columns of a timed result are used for
    the peak velocity and acceleration). The reference is aligned exactly
    as 'laptraj edit' aligns it: the align stage with the same constraints
    (and the --config file's align parameters), so distances are measured
    to the aligned reference; the original_* keys measure against REFERENCE
    as recorded, and the alignment_* keys give the alignment itself. A
    result with another number of samples (a retimed output) is resampled
    by arc length onto the reference's samples, as the 'comparison' key
    says. Example:

        laptraj metrics demo.csv edited.csv -c moves.yaml --format json

    Keys: """
    check_not_same(output, reference, result, constraints_path, config_path)
    config = read_config_file(config_path)
    trajectory, resolved, aligned, aligned_q, transform = load_aligned(
        reference, constraints_path, config, align)
    points, times, velocities, accelerations = read_result(result, trajectory)
    for path, coordinates in ((reference, trajectory.points), (result, points)):
        check_named_scale(path, coordinates, "measured", "measuring")
    if aligned is not trajectory.points:  # moved by the alignment onto the targets
        check_named_scale(constraints_path or reference, aligned, "measured", "measuring")
    values = compute_metrics(
        aligned, points, resolved.indices, resolved.targets, mu=mu, times=times,
        velocities=velocities, accelerations=accelerations,
        axes=trajectory.coordinate_columns, laplacian_weights=laplacian_weights(config),
        original=trajectory.points, alignment=transform, resample=True,
        closed=resolved.closed)
    if aligned_q is not None:
        values.update(pose_metrics(result, aligned_q, resolved))
    if resolved.kinds & GEOMETRIC_KINDS:
        kinds = constraint_metrics(resolved, points, len(points) == trajectory.n)
        check_finite(kinds, source_name(constraints_path or "constraints"))
        values.update(kinds)
    check_finite(values, source_name(result))
    writer = write_metrics_json if out_format == "json" else write_metrics_table
    emit(output, lambda stream: writer(stream, values))


metrics.help = (metrics.help or "") + _KEYS_HELP + ", " + \
    ", ".join(k.replace("{axis}", "<axis>") for k in ORIGINAL_KEYS) + \
    "; for a result with a t column also duration, derivatives, peak_velocity_<axis> and " \
    "peak_acceleration_<axis>; for pose trajectories (qx, qy, qz, qw columns) also " \
    "orientation_constraints, orientation_constraint_error_max, " \
    "orientation_shape_deviation_rms, orientation_shape_deviation_max and max_rotation " \
    "(radians), and for timed pose results peak_angular_velocity (rad/s, from the wx, wy, " \
    "wz columns or finite differences) and derivatives_angular; with tolerance, region, " \
    "direction, bounds or obstacle constraints also clearance_min and violation_<kind> " \
    "(0 when met)."
