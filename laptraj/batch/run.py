"""A whole batch: :func:`run_batch` chains planning and execution; the summary JSON.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

from laptraj.batch.executors import open_executor, run_jobs
from laptraj.batch.lock import output_lock, remove_stale
from laptraj.batch.paths import check_folders
from laptraj.batch.planning import plan
from laptraj.batch.records import STATUSES, BatchReport, FileResult
from laptraj.batch.work import _load_constraints, _put
from laptraj.io import (
    write_atomic,
)
from laptraj.io.lerobot import looks_like_dataset
from laptraj.pipeline import Pipeline, build_pipeline
from laptraj.trajectory import orientation_choice


def run_batch(
    input_dir: str,
    output_dir: str,
    config: Pipeline | Mapping[str, Any] | None = None,
    *,
    shared_constraints: str | None = None,
    recursive: bool = False,
    overwrite: bool = False,
    precision: int | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    exclude: Iterable[str] = (),
    chunk_size: int | None = None,
    orientation: Any = None,
    normalize: bool = False,
    columns: Sequence[str] | None = None,
    on_start: Callable[[int], None] | None = None,
    on_results: Callable[[list[FileResult]], None] | None = None,
) -> BatchReport:
    """Process every trajectory file of a folder with one pipeline.

    Parameters
    ----------
    input_dir, output_dir : str
        Outputs keep their relative paths (and formats) under ``output_dir``,
        which is created if needed.
    config : Pipeline or dict, optional
        The pipeline (default ``align,laplace,arap``); validated here, once.
    shared_constraints : str, optional
        Constraints for files without their own ``<stem>.constraints.*``
        (offsets and negative indices make one file fit many trajectories).
    recursive, overwrite : bool
    precision : int, optional
        Significant digits of written numbers (default: exact).
    workers : int, optional
        Local worker processes (default: the number of CPUs).
    scheduler : str, optional
        Dask scheduler address; replaces the local workers.
    exclude : iterable of str
        Files to leave out of discovery (the pipeline file).
    chunk_size : int, optional
    orientation : str, sequence of str or False, optional
        The orientation columns of every file (``--orientation``): by
        default ``qx, qy, qz, qw`` where a file has them; ``"none"`` or
        False: every column is a position; else four names (see
        :func:`laptraj.job.read_options`).
    normalize : bool
        Accept quaternions that are not unit and normalise them (``--normalize``).
    columns : sequence of str, optional
        The columns to edit (``--columns``) in tables (Parquet) and arrays (NumPy).
    on_start : callable, optional
        Called with the number of discovered files before work starts.
    on_results : callable, optional
        Called with each batch of finished results (skipped files first).

    Returns
    -------
    BatchReport

    Raises
    ------
    InputError
        Bad folders, pipeline or shared constraints, or no files: nothing
        was done. Problems with single files are in the report instead.
    """
    start = time.perf_counter()
    pipeline = config if isinstance(config, Pipeline) else build_pipeline(config)
    plain = pipeline.describe()
    orientation = orientation_choice(orientation)  # a bad value fails once, before any work
    if shared_constraints is not None:
        _load_constraints(shared_constraints, shared_constraints)  # fail early, once
    if looks_like_dataset(input_dir):
        from laptraj.batch.dataset import run_dataset

        return run_dataset(input_dir, output_dir, pipeline, shared_constraints=shared_constraints,
                           overwrite=overwrite, precision=precision, columns=columns,
                           orientation=orientation, normalize=normalize,
                           workers=workers, scheduler=scheduler, on_start=on_start,
                           on_results=on_results)
    check_folders(input_dir, output_dir)
    created = not os.path.isdir(output_dir)
    os.makedirs(output_dir, exist_ok=True)
    try:
        with output_lock(output_dir):
            remove_stale(output_dir)  # left by a killed run: resume cleanly
            the_plan = plan(
                input_dir, output_dir,
                shared_constraints=shared_constraints,
                recursive=recursive,
                overwrite=overwrite,
                exclude=exclude,
                needs_constraints=any(stage.needs_constraints for stage, _ in pipeline.steps),
            )
            _announce(the_plan, on_start, on_results)
            options = {"precision": precision, "overwrite": overwrite,
                       "orientation": orientation, "normalize": normalize,
                       "columns": list(columns) if columns else None}
            ran, used = _run_plan(the_plan.jobs, plain, options, (workers, scheduler),
                                  chunk_size, on_results)
    finally:
        if created:  # nothing was written: leave no empty folder behind
            with contextlib.suppress(OSError):
                os.rmdir(output_dir)
    by_path = {r.path: r for r in (*the_plan.decided, *ran)}
    results = tuple(by_path[p] for p in the_plan.paths)
    return BatchReport(results, time.perf_counter() - start, used)


def _announce(the_plan, on_start, on_results) -> None:
    """Tell the callbacks how many files there are, and the files already decided."""
    if on_start is not None:
        on_start(len(the_plan.paths))
    if on_results is not None and the_plan.decided:
        on_results(list(the_plan.decided))


def _run_plan(jobs, plain: Mapping[str, Any], options: Mapping[str, Any],
              executor_options: tuple[int | None, str | None], chunk_size: int | None,
              on_results) -> tuple[list[FileResult], int]:
    """Run the planned jobs; their results and the number of workers used (0: none)."""
    if not jobs:
        return [], 0
    with open_executor(*executor_options, tasks=len(jobs)) as (executor, used):
        ran = run_jobs(jobs, plain, options, executor, workers=used,
                       chunk_size=chunk_size, on_results=on_results)
    return ran, used


def summary(report: BatchReport, **about: Any) -> dict[str, Any]:
    """The report as plain, JSON-ready data.

    Keys: the ``about`` items (e.g. ``input``, ``output``, ``pipeline``,
    ``scheduler``), ``workers``, ``totals`` (``files``, ``done``,
    ``skipped``, ``failed``, ``not_converged``: done files whose iterative
    stages did not all converge, ``seconds``: wall time) and ``files``: one
    record per file with ``path``, ``status``, ``reason``, ``seconds``,
    ``constraint_error``, ``converged`` and ``stages`` (see :class:`FileResult`).
    """
    totals: dict[str, Any] = {"files": len(report.results)}
    totals.update({status: report.count(status) for status in STATUSES})
    totals["not_converged"] = sum(1 for r in report.results if r.converged is False)
    totals["seconds"] = report.seconds
    return {**about, "workers": report.workers, "totals": totals,
            "files": [r.record() for r in report.results]}


def write_summary(path: str, data: Mapping[str, Any]) -> None:
    """Write :func:`summary` data as strict JSON (no NaN), atomically."""
    text = json.dumps(data, indent=2, allow_nan=False) + "\n"
    write_atomic(path, lambda stream: _put(stream, text))
