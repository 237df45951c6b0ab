"""``laptraj plot``: a reference and edited trajectories in one figure."""

from __future__ import annotations

import os

import click

from laptraj.errors import InputError
from laptraj.plot import figure_format, plot_trajectories, save_figure

from .common import Command, check_not_same, command_errors, hold_value, source_name
from .ioopts import load_aligned, read_config_file, read_input, read_result
from .stageopts import FloatList, param_callback


def result_label(path: str) -> str:
    """Legend entry of a result file: its name without folder and extension."""
    return "stdin" if path == "-" else os.path.splitext(os.path.basename(path))[0]


@click.command(cls=Command)
@click.argument("reference", metavar="REFERENCE")
@click.argument("results", metavar="RESULT [MORE ...]", nargs=-1, required=True)
@click.option("-c", "--constraints", "constraints_path", metavar="FILE",
              help="Constraints file: targets are marked and the reference is aligned.")
@click.option("-o", "--output", metavar="FILE", required=True,
              help="Figure file; the format comes from the extension (.png, .svg, .pdf).")
@click.option("--profile", is_flag=True,
              help="Add velocity and acceleration over time (for inputs with a t column).")
@click.option("--vmax", type=FloatList(), callback=param_callback("retime", "vmax"),
              help="Velocity limit to draw with --profile: one "
              "value for all axes or one per axis.")
@click.option("--amax", type=FloatList(), callback=param_callback("retime", "amax"),
              help="Acceleration limit to draw with --profile.")
@click.option("--title", help="Figure title (default: the file names).")
@click.option("--label", "labels", multiple=True, metavar="TEXT",
              help="Legend entry of a result, once per result in order (default: file names).")
@click.option("--config", "config_path", metavar="FILE",
              help="Pipeline file: its align parameters are used to align the reference.")
@click.option("--align/--no-align", default=True, show_default=True,
              help="Draw the reference aligned with the constraints, as 'edit' aligns it.")
@click.option("--hold-until", "hold", metavar="INDEX|T", callback=hold_value,
              help="Draw samples up to INDEX (or time T) of REFERENCE as executed (a thick "
                   "black line); default: the constraints file's hold, if any.")
@command_errors
def plot(reference: str, results: tuple[str, ...], constraints_path: str | None, output: str,
         profile: bool, vmax, amax, title: str | None, labels: tuple[str, ...],
         config_path: str | None, align: bool, hold: tuple | None) -> None:
    """Draw REFERENCE and one or more results overlaid, with the constraint targets.

    The reference is drawn aligned as 'laptraj edit' aligns it (the align
    stage with the same constraints), with the input as recorded as a thin
    dashed line; targets are black dots. Two
    coordinates give one panel, three give the xy, xz and yz projections.
    Example:

        laptraj plot demo.csv edited.csv arap.csv -c moves.yaml -o figure.png
    """
    figure_format(output)
    check_not_same(output, reference, constraints_path, config_path, *results)
    if labels and len(labels) != len(results):
        raise click.BadParameter(f"got {len(labels)} labels for {len(results)} results",
                                 param_hint="'--label'")
    config = read_config_file(config_path)
    trajectory, resolved, aligned, aligned_q, _ = load_aligned(reference, constraints_path, config,
                                                            align)
    drawn, timings, poses = _read_results(results, trajectory, aligned_q is not None)
    _check_profile(reference, results, trajectory, timings if profile else None, vmax, amax)
    executed = _executed(trajectory, resolved, hold)
    names = ", ".join(result_label(p) for p in results)
    # The samples a hold keeps are not targets to draw; with a hold, align is skipped
    # (edit skips it), whether the hold is in the constraints file or given here.
    shown = resolved.indices > len(executed) + 1 if executed is not None else slice(None)
    aligned_drawn = bool(align and len(resolved.indices) and executed is None)
    if executed is not None:
        aligned = trajectory.points
    figure = plot_trajectories(
        aligned, drawn, resolved.indices[shown], resolved.targets[shown],
        labels=list(labels) if labels else [result_label(p) for p in results],
        reference_label="reference (aligned)" if aligned_drawn else "reference",
        axes=trajectory.coordinate_columns,
        title=title if title is not None else f"{names} vs {result_label(reference)}",
        profile=profile, reference_times=trajectory.times, timings=timings,
        vmax=vmax, amax=amax,
        original=trajectory.points if aligned_drawn else None,
        system=resolved,
        orientations=None if aligned_q is None else (aligned_q, poses),
        executed=executed)
    save_figure(figure, output)


def _read_results(results, trajectory, poses: bool):
    """Each result's points, timing ``(t, v, a)`` or None, and with ``poses`` its orientations."""
    drawn, timings, orientations = [], [], []
    for path in results:
        points, times, velocities, accelerations = read_result(path, trajectory)
        drawn.append(points)
        timings.append(None if times is None else (times, velocities, accelerations))
        if poses:
            orientations.append(read_input(path, None).trajectory.orientation)
    return drawn, timings, orientations


def _check_profile(reference: str, results, trajectory, timings, vmax, amax) -> None:
    """Refuse --profile (``timings`` given) with nothing timed, and limits of the wrong length."""
    if timings is not None and trajectory.times is None and all(t is None for t in timings):
        files = ", ".join(source_name(p) for p in (reference, *results))
        raise InputError(f"{files}: --profile needs a timed trajectory (a t column), "
                         "and none of these has one")
    for option, value in (("--vmax", vmax), ("--amax", amax)):
        if value is not None and len(value) not in (1, trajectory.d):
            raise InputError(
                f"{source_name(reference)}: {option} needs 1 value or {trajectory.d} (one per "
                f"axis: {', '.join(trajectory.coordinate_columns)}), got {len(value)}")


def _executed(trajectory, resolved, hold):
    """The executed prefix to draw: from --hold-until, else the constraints' hold."""
    from laptraj.constraints.kinds.hold import last_executed

    if hold is not None:
        how, value, where = hold
        k = last_executed(how, value, trajectory.times, trajectory.n, where)
    elif "hold" in resolved.extra:
        k = resolved.extra["hold"].until
    else:
        return None
    return trajectory.points[: k + 1]
