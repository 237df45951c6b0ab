"""``laptraj batch``: one pipeline over a folder of trajectories, in parallel."""

from __future__ import annotations

import os
import sys
from typing import Any

import click

from laptraj.batch import (
    FAILED,
    BatchReport,
    FileResult,
    is_inside,
    run_batch,
    summary,
    write_summary,
)
from laptraj.errors import InputError

from .common import Command, as_typed, check_not_same, command_errors, fail, one_line, pose_options
from .ioopts import _columns, load_pipeline, precision_option
from .stageopts import config_option, stage_options, stage_overrides, stages_option

#: Exit status when some files failed and others were processed.
SOME_FAILED = 3

#: The most local worker processes ``--workers`` starts (each one imports numpy and
#: the solvers; beyond a machine's cores they only cost memory).
MAX_WORKERS = 1024


class _Progress:
    """A progress bar on stderr, only when stderr is a terminal."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.bar: Any = None

    def start(self, total: int) -> None:
        if self.enabled:
            self.bar = click.progressbar(length=total, label="laptraj batch", file=sys.stderr)
            self.bar.__enter__()

    def update(self, results: list[FileResult]) -> None:
        if self.bar is not None:
            self.bar.update(len(results))

    def finish(self) -> None:
        if self.bar is not None:
            self.bar.__exit__(None, None, None)
            self.bar = None


def _report(report: BatchReport, quiet: bool) -> None:
    counts = ", ".join(f"{report.count(s)} {s}" for s in ("done", "skipped", "failed"))
    if not quiet:
        workers = f", {report.workers} worker{'s' if report.workers != 1 else ''}" \
            if report.workers else ""
        click.echo(f"{len(report.results)} {report.unit}: {counts} "
                   f"({report.seconds:.2f} s{workers})", err=True)
    for result in report.failures:
        click.echo(f"failed: {one_line(as_typed(result.reason or ''))}", err=True)
    for result in report.results:
        line = result.not_converged()
        if line is not None:
            click.echo(f"not converged: {line}", err=True)



def check_summary_path(summary_path: str | None, input_dir: str, output_dir: str,
                       *inputs: str | None) -> None:
    """Refuse, before any work, a summary that could not be written or would replace data.

    Refused: a folder, an input, the config or constraints file, a path inside
    the input folder, one of the outputs, and a missing folder (unless it is
    the output folder, which the batch creates).
    """
    if not summary_path:
        return
    check_not_same(summary_path, *inputs)
    if is_inside(summary_path, input_dir):
        raise InputError(f"{summary_path}: the summary would be written inside the input "
                         f"folder {input_dir}; choose a path outside it")
    folder = os.path.dirname(os.path.abspath(summary_path))
    if not os.path.isdir(folder) and os.path.realpath(folder) != os.path.realpath(output_dir):
        raise InputError(f"{summary_path}: the folder {folder} does not exist")
    if is_inside(summary_path, output_dir):
        rel = os.path.relpath(os.path.realpath(summary_path), os.path.realpath(output_dir))
        source = os.path.join(input_dir, rel)
        if os.path.isfile(source):
            raise InputError(f"{summary_path}: the summary would replace the output of "
                             f"{source}; choose another path")


@click.command(cls=Command)
@click.argument("input_dir", metavar="INPUT_DIR")
@click.option("-o", "--output", "output_dir", metavar="OUTPUT_DIR", required=True,
              help="Output folder (created if needed); outputs keep their relative paths.")
@config_option
@click.option("-c", "--constraints", "constraints_path", metavar="FILE",
              help="Shared constraints for files without their own <stem>.constraints.yaml.")
@stages_option
@click.option("--workers", type=click.IntRange(min=1, max=MAX_WORKERS), metavar="N",
              help=f"Local worker processes (default: the number of CPUs), at most "
                   f"{MAX_WORKERS}; never more than the files to do.")
@click.option("--scheduler", metavar="ADDRESS",
              help="Run on a Dask distributed cluster (e.g. tcp://host:8786); needs "
                   "laptraj[dask].")
@click.option("-r", "--recursive", is_flag=True, help="Also process subfolders.")
@click.option("--overwrite", is_flag=True, help="Replace existing outputs (default: skip them).")
@click.option("-q", "--quiet", is_flag=True,
              help="No progress bar and no counts line; failures are still listed.")
@click.option("--summary", "summary_path", metavar="FILE",
              help="Write per-file status, reason, seconds and constraint error as JSON.")
@click.option("--columns", "columns", metavar="LIST", callback=_columns,
              help="Comma-separated columns to edit in Parquet files and LeRobot datasets "
                   "(default: every floating-point column); for .npy the array's column "
                   "names.")
@precision_option
@pose_options
@stage_options
@click.pass_context
@command_errors
def batch(ctx: click.Context, input_dir: str, output_dir: str, config_path: str | None,
          constraints_path: str | None, stages: str | None, workers: int | None,
          scheduler: str | None, recursive: bool, overwrite: bool, quiet: bool,
          summary_path: str | None, columns: tuple[str, ...] | None, precision: int | None,
          orientation: str | None, normalize: bool, **kwargs: Any) -> None:
    """Run one pipeline on every trajectory file of INPUT_DIR.

    Files: *.csv, *.yaml, *.yml, *.npy, *.npz, *.parquet (not hidden ones,
    not *.constraints.* and not the --config / -c files). Each file's constraints come from
    <stem>.constraints.yaml (or .yml, .csv) beside it, else from the shared
    -c file; a file with neither fails. Existing outputs are skipped unless
    --overwrite, so a re-run resumes. Pose files (qx,qy,qz,qw columns, or
    those --orientation names) get their orientations edited as by 'laptraj
    edit'. Examples:

        laptraj batch demos/ -o edited/ --config pipeline.yaml -c moves.yaml

        laptraj batch demos/ -o edited/ --scheduler tcp://dask-scheduler:8786

    A LeRobot v3 dataset (a folder with meta/info.json and
    data/chunk-*/file-*.parquet) is edited episode by episode into a new
    dataset of the same layout, with each episode's constraints from
    episode_000003.constraints.yaml (.yml, .csv) in the dataset folder, else
    -c; it is written whole or, if any episode fails, not at all:

        laptraj batch dataset/ -o edited/ --columns observation.state -c moves.yaml

    Exit status: 0 every file done or skipped, 3 some files failed, 1
    nothing could be done (bad arguments, no files, every file failed, a
    dataset episode failed).
    """
    if workers is not None and scheduler:
        raise click.UsageError("--workers and --scheduler cannot be combined "
                               "(the cluster's workers do the work)")
    overrides = stage_overrides(kwargs)
    check_summary_path(summary_path, input_dir, output_dir, config_path, constraints_path)
    pipeline = load_pipeline(config_path, stages, overrides)
    progress = _Progress(sys.stderr.isatty() and not quiet)
    try:
        report = run_batch(
            input_dir, output_dir, pipeline,
            shared_constraints=constraints_path,
            recursive=recursive,
            overwrite=overwrite,
            precision=precision,
            workers=workers,
            scheduler=scheduler,
            exclude=[p for p in (config_path, summary_path) if p],
            orientation=orientation,
            normalize=normalize,
            columns=columns,
            on_start=progress.start,
            on_results=progress.update,
        )
    finally:
        progress.finish()
    if summary_path:
        write_summary(summary_path, summary(
            report, input=input_dir, output=output_dir, pipeline=pipeline.describe(),
            constraints=constraints_path, scheduler=scheduler))
    _report(report, quiet)
    failed = report.count(FAILED)
    if failed and report.unit == "episodes":
        raise fail(f"no dataset written: {failed} of {len(report.results)} episodes failed")
    if failed and failed == len(report.results):
        raise fail(f"no file could be processed: all {failed} failed")
    if failed:
        ctx.exit(SOME_FAILED)
