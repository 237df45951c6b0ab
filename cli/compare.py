"""``laptraj compare``: run several methods on one input, measure and draw them."""

from __future__ import annotations

import contextlib
import functools
import os
from collections.abc import Callable
from typing import IO, Any

import click

from laptraj.compare import METHODS, run_methods, stage_params, unsupported_message
from laptraj.errors import ConstraintError, InputError
from laptraj.io import write_trajectory
from laptraj.io.atomic import write_all_atomic
from laptraj.metrics import METRIC_KEYS, ORIGINAL_KEYS, compute_metrics
from laptraj.stages import STAGES
from laptraj.stages.align import Similarity

from .common import (
    Command,
    check_named_scale,
    check_not_same,
    command_errors,
    format_value,
    source_name,
)
from .ioopts import load_inputs, read_config_file
from .stageopts import param_callback

#: Rows of report.md where the smallest value is the best one (set in bold).
_LOWER_IS_BETTER = {
    "constraint_error_max", "constraint_error_rms", "angle_deviation_rms", "angle_deviation_max",
    "length_deviation_rms", "length_deviation_max", "arap_cost", "laplacian_deviation_rms",
    "laplacian_deviation_max", "hausdorff", "frechet", "max_displacement",
}
_NOT_IN_REPORT = {"samples", "constraints", "mu", "max_displacement_index", "derivatives",
                  "reference_path_length", "comparison"}

#: Values this close (relative) are ties in report.md's "best" (bold) marking.
TIE_RELATIVE = 1e-9
#: Distance-like values below this fraction of the reference's path length
#: (dimensionless ones below this itself) are rounding, and tie with each other.
TIE_FLOOR = 1e-12

#: Rows measured in lengths (their rounding floor scales with the path length).
_LENGTHS = {"constraint_error_max", "constraint_error_rms", "laplacian_deviation_rms",
            "laplacian_deviation_max", "hausdorff", "frechet", "max_displacement"}


#: Methods that refuse a closed path (closed: true).
NOT_ON_A_LOOP = ("svd-arap", "shear")


def _check_loop_methods(constraints_path: str, names: list[str]) -> None:
    """A closed path: the methods that cannot keep a loop are named, with the fix."""
    refused = [n for n in names if n in NOT_ON_A_LOOP]
    if refused:
        kept = [n for n in names if n not in NOT_ON_A_LOOP] or ["laplace", "arap"]
        raise ConstraintError(
            f"{source_name(constraints_path)}: closed: {', '.join(refused)} "
            f"{'does' if len(refused) == 1 else 'do'} not support a closed path; "
            f"leave {'it' if len(refused) == 1 else 'them'} out: --methods {','.join(kept)}")


def parse_methods(text: str) -> list[str]:
    """Split and check ``--methods``; a bad name is a usage error."""
    names = [s.strip() for s in text.split(",") if s.strip()]
    bad = [n for n in names if n not in METHODS]
    if bad or not names:
        raise click.BadParameter(
            f"unknown method {bad[0]!r}" if bad else "no methods given",
            param_hint="'--methods'") from None
    if len(set(names)) != len(names):
        raise click.BadParameter("a method is listed twice", param_hint="'--methods'")
    return names


# ------------------------------------------------------------- outputs


def write_metrics_csv(stream: IO[str], runs, table) -> None:
    """One row per method: name, run times, then every metric (empty for None)."""
    keys = list(table[0])
    stream.write(",".join(["method", "stage_time_s", "total_time_s", *keys]) + "\n")
    for run, values in zip(runs, table, strict=True):
        cells = [run.name, repr(run.stage_time), repr(run.total_time)]
        cells += ["" if values[k] is None else repr(values[k]) if isinstance(values[k], float)
                  else str(values[k]) for k in keys]
        stream.write(",".join(cells) + "\n")


def _ms(seconds: float) -> float:
    """Seconds as milliseconds with 3 significant digits."""
    return float(f"{1000 * seconds:.3g}")


def best_marks(values: list[Any], floor: float = 0.0) -> list[bool]:
    """Which values are the best (smallest) by more than rounding.

    Values tie with the smallest when they are within ``TIE_RELATIVE`` of it
    (relative), print the same, or are both at most ``floor`` in size. All
    tied values are marked, or none when every number ties (no method is
    better).
    """
    numbers = [v for v in values if isinstance(v, (int, float)) and not isinstance(v, bool)]
    if len(numbers) < 2:
        return [False] * len(values)
    low = min(numbers)

    def ties(v: Any) -> bool:
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            return False
        return (abs(v - low) <= TIE_RELATIVE * max(abs(v), abs(low))
                or format_value(v) == format_value(low)
                or max(abs(v), abs(low)) <= floor)

    marks = [ties(v) for v in values]
    return [False] * len(values) if sum(marks) == len(numbers) else marks


def _row(label: str, values: list[Any], best: bool, floor: float = 0.0) -> str:
    cells = [format_value(v) for v in values]
    if best:
        cells = [f"**{c}**" if mark else c
                 for c, mark in zip(cells, best_marks(values, floor), strict=True)]
    return f"| {label} | " + " | ".join(cells) + " |\n"


def _starts(names: list[str]) -> str:
    """One sentence on what each method starts from."""
    post = [f"`{n}`" for n in names if METHODS[n].start == "laplace"]
    parts = ["every method starts from the same alignment"]
    if post:
        parts.append(f"{', '.join(post)} post-process{'es' if len(post) == 1 else ''} "
                     "the laplace result")
    if "shear" in names:
        parts.append("`shear` works on the aligned reference")
    return "; ".join(parts).capitalize() + "."


def _alignment(transform, axes) -> str:
    """One sentence on what ``align`` did to the input."""
    figures = transform.figures()
    shift = ", ".join(f"{a} {format_value(float(v))}"
                      for a, v in zip(axes, figures["translation"], strict=True))
    turn = (f"rotated it by {figures['rotation_deg']:.4g} degrees" if len(axes) == 2
            else "rotated it by " + ", ".join(f"{v:.4g}" for v in figures["rotation_angles_deg"])
            + " degrees (its planes' angles)" if len(axes) > 2 else "did not rotate it")
    return (f"The alignment scaled the input by {figures['scale']:.6g}, {turn} and translated "
            f"it by ({shift}).")


def _count(k: int, one: str, many: str) -> str:
    return f"{k} {one if k == 1 else many}"


def _constraint_summary(resolved) -> str:
    """What the constraints file asks for, kind by kind.

    For example "1 position target, 2 obstacles with clearance 0.5".
    """
    k = len(resolved.indices)
    parts = [_count(k, "position target", "position targets")] if k else []
    for items, one, many in ((resolved.balls, "tolerance ball", "tolerance balls"),
                             (resolved.regions, "region", "regions"),
                             (resolved.directions, "direction", "directions"),
                             (resolved.obstacles, "obstacle", "obstacles")):
        if items:
            parts.append(_count(len(items), one, many))
    if resolved.obstacles:
        parts[-1] += f" with clearance {resolved.clearance:g}"
    if resolved.bounds is not None:
        parts.append("workspace bounds")
    if resolved.closed:
        parts.append("a closed path")
    return ", ".join(parts) if parts else "no constraints"


def write_report(stream: IO[str], *, input_name: str, constraints_name: str, trajectory,
                 resolved, runs, table, mu: float, transform) -> None:
    """The Markdown report: inputs, the figure, metrics side by side, definitions."""
    names = [r.name for r in runs]
    length = table[0]["reference_path_length"]
    stream.write(f"# laptraj compare: {input_name}\n\n")
    stream.write(
        f"Input `{input_name}` ({trajectory.n} samples, {trajectory.d} coordinates: "
        f"{', '.join(trajectory.coordinate_columns)}), constraints `{constraints_name}` "
        f"({_constraint_summary(resolved)}). {_starts(names)} "
        f"{_alignment(transform, trajectory.coordinate_columns)} "
        "Distances are to the aligned reference "
        f"(path length {length:.6g}), except `original_displacement_*`, which are to the "
        f"input as recorded; mu = {mu:g}. Best values are in bold, only where they are better "
        f"by more than rounding (within {TIE_RELATIVE:g} relative, or both below "
        f"{TIE_FLOOR:g} of the path length, is a tie).\n\n")
    stream.write("![overlay of the input, the aligned reference and the results]"
                 "(overlay.png)\n\n")
    stream.write("| metric | " + " | ".join(names) + " |\n")
    stream.write("|---|" + "---:|" * len(names) + "\n")
    stream.write(_row("run time, ms (this method's stage)",
                      [_ms(r.stage_time) for r in runs], True))
    stream.write(_row("run time, ms (align to result)", [_ms(r.total_time) for r in runs], True))
    shown = [k for k in table[0]
             if k not in _NOT_IN_REPORT and not k.startswith("alignment_")
             and any(values[k] is not None for values in table)]
    for key in shown:
        floor = TIE_FLOOR * length if key in _LENGTHS else TIE_FLOOR
        stream.write(_row(f"`{key}`", [values[key] for values in table],
                          key in _LOWER_IS_BETTER, floor))
    stream.write("\n## Methods\n\n")
    for run in runs:
        stream.write(f"- `{run.name}`: {METHODS[run.name].description}; "
                     f"result in `{run.name}.csv`.\n")
    stream.write("\n## Metrics\n\n")
    for key, meaning in {**METRIC_KEYS, **ORIGINAL_KEYS}.items():
        if key in shown:
            stream.write(f"- `{key}`: {meaning}.\n")
    if any(k.startswith("peak_") for k in shown):
        stream.write("- `peak_velocity_<axis>`, `peak_acceleration_<axis>`: largest |velocity| "
                     "and |acceleration| along the axis, by finite differences over the input's "
                     "time column.\n")
    stream.write("\nRun times are wall-clock times of one run on this machine.\n")


@click.command(cls=Command)
@click.argument("trajectory", metavar="TRAJECTORY")
@click.option("-c", "--constraints", "constraints_path", metavar="FILE", required=True,
              help="Constraints file (YAML, or CSV with an 'index' column).")
@click.option("-o", "--output", "folder", metavar="FOLDER", required=True,
              help="Folder for the results, metrics.csv, report.md and overlay.png "
                   "(created if missing).")
@click.option("--methods", default=",".join(METHODS), show_default=True, metavar="LIST",
              help=f"Comma-separated methods to run, in order ({', '.join(METHODS)}).")
@click.option("--mu", type=float, callback=param_callback("arap", "mu"),
              help="mu of the relaxed ARAP methods and of arap_cost (default: the config's "
                   "arap.mu, else 0.1).")
@click.option("--config", "config_path", metavar="FILE",
              help="Pipeline file: the parameters of its stage sections are used (its stage "
                   "list is not).")
@command_errors
def compare(trajectory: str, constraints_path: str, folder: str, methods: str,
            mu: float | None, config_path: str | None) -> None:
    """Run several methods on TRAJECTORY and write a side-by-side report.

    Every method starts from the same alignment (align stage): laplace edits
    the aligned reference; arap, arap-fast, svd-arap and smooth post-process
    the laplace result; shear shears the aligned reference. FOLDER receives
    <method>.csv for each method, metrics.csv (one row per method),
    report.md (the metrics side by side with run times) and overlay.png.
    Example:

        laptraj compare demo.csv -c moves.yaml -o report/ --methods laplace,arap
    """
    from laptraj.plot import figure_bytes, plot_trajectories

    names = parse_methods(methods)
    outputs = _outputs(folder, names, trajectory, constraints_path, config_path)
    config = read_config_file(config_path)
    traj, resolved = load_inputs(trajectory, constraints_path, None)
    check_named_scale(trajectory, traj.points, "compared", "compare")
    if resolved.count == 0:
        raise ConstraintError(f"{source_name(constraints_path)}: no constraints; compare's "
                              "methods need at least one (align moves the reference onto them)")
    if resolved.closed:
        _check_loop_methods(constraints_path, names)
    refusal = unsupported_message(names, resolved, config, source_name(constraints_path))
    if refusal is not None:
        raise ConstraintError(refusal)
    aligned, runs, mu = run_methods(traj, resolved, config, names, mu)
    weights = stage_params(STAGES["laplace"], config, {})["weights"]
    transform = Similarity.from_figures(aligned.reports[-1].figures, traj.d)
    table = [compute_metrics(aligned.reference, run.points, resolved.indices, resolved.targets,
                             mu=mu, times=traj.times, axes=traj.coordinate_columns,
                             laplacian_weights=weights, original=traj.points,
                             alignment=transform, closed=resolved.closed) for run in runs]
    input_name = source_name(trajectory)
    figure = plot_trajectories(
        aligned.reference, [r.points for r in runs], resolved.indices, resolved.targets,
        labels=names, reference_label="reference (aligned)", axes=traj.coordinate_columns,
        title=f"{os.path.basename(input_name)}: {', '.join(names)}", original=traj.points,
        system=resolved)

    # Everything is rendered, then written all or nothing: no file of the
    # folder is replaced unless every one of them could be written.
    image = figure_bytes(figure, outputs["overlay.png"])
    files: list[tuple[str, Callable[[Any], None], bool]] = [
        (outputs[run.name], functools.partial(write_trajectory, trajectory=traj.with_points(
            run.points), fmt="csv"), False) for run in runs]
    files += [
        (outputs["metrics.csv"], lambda s: write_metrics_csv(s, runs, table), False),
        (outputs["report.md"], lambda s: write_report(
            s, input_name=input_name, constraints_name=source_name(constraints_path),
            trajectory=traj, resolved=resolved, runs=runs, table=table, mu=mu,
            transform=transform), False),
        (outputs["overlay.png"], lambda s: s.write(image), True),
    ]
    _write_folder(folder, files)


def _outputs(folder: str, names: list[str], *inputs: str | None) -> dict[str, str]:
    """The path of every file compare writes, by method or file name; none replaces an input."""
    outputs = {n: os.path.join(folder, f"{n}.csv") for n in names}
    for extra in ("metrics.csv", "report.md", "overlay.png"):
        outputs[extra] = os.path.join(folder, extra)
    for path in outputs.values():
        check_not_same(path, *inputs)
    if os.path.exists(folder) and not os.path.isdir(folder):
        raise InputError(f"{folder}: exists and is not a folder")
    return outputs


def _write_folder(folder: str, files) -> None:
    """Write every file, all or nothing; a folder made for them goes if they fail."""
    created = not os.path.isdir(folder)
    os.makedirs(folder, exist_ok=True)
    try:
        write_all_atomic(files)
    except BaseException:
        if created:
            with contextlib.suppress(OSError):
                os.rmdir(folder)
        raise
