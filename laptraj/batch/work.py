"""The per-file work of a batch, run in the workers.

:func:`process_chunk` (the unit of work sent to a worker: a module-level
function of plain arguments) builds the pipeline once per process and runs
:func:`process_file`'s work on each file: read, resolve the constraints,
run the pipeline, write the result atomically. A bad file never raises: its
failure is in its :class:`~laptraj.batch.FileResult`.
"""

from __future__ import annotations

import functools
import io
import json
import math
import os
import time
from collections.abc import Mapping, Sequence
from typing import IO, Any

import numpy as np

from laptraj.batch.paths import output_path
from laptraj.batch.planning import _exists_reason
from laptraj.batch.records import DONE, FAILED, SKIPPED, FileResult, Job, _one_line
from laptraj.constraints import ConstraintSet
from laptraj.errors import InputError, LaptrajError
from laptraj.io import write_atomic
from laptraj.io.text import prefer_arrow
from laptraj.job import load, read_constraints_file, read_options, render, run
from laptraj.pipeline import Pipeline, build_pipeline

_PIPELINES: dict[str, Pipeline] = {}


def pipeline_for(config: Mapping[str, Any]) -> Pipeline:
    """The pipeline of a plain config dict, built once per process and config."""
    key = json.dumps(config, sort_keys=True, default=str)
    pipeline = _PIPELINES.get(key)
    if pipeline is None:
        pipeline = _PIPELINES[key] = build_pipeline(config)
    return pipeline


def _read_text(path: str, name: str) -> str:
    from laptraj.io.bounded import read_text_bounded

    try:
        with open(path, "rb") as stream:
            return read_text_bounded(stream, name)
    except IsADirectoryError:
        raise InputError(f"{name}: is a folder, expected a file") from None


def _load_constraints(path: str, name: str) -> ConstraintSet:
    return read_constraints_file(io.StringIO(_read_text(path, name)), name)


def _constraint_error(state) -> float | None:
    if len(state.indices) == 0:
        return None
    gap = np.linalg.norm(state.points[state.indices] - state.targets, axis=1)
    value = float(gap.max())
    return value if math.isfinite(value) else None


def _cached_constraints(job: Job, cache: dict[str, ConstraintSet]) -> ConstraintSet | None:
    """The job's constraints (None: none), each file read once per worker."""
    if job.constraints is None:
        return None
    if job.constraints not in cache:
        cache[job.constraints] = _load_constraints(
            job.constraints, job.constraints_name or job.constraints)
    return cache[job.constraints]


def _write_output(job: Job, data: bytes) -> None:
    """Write the rendered result to the job's output, its folders made as needed."""
    out = _safe_output(job)
    folder = os.path.dirname(out)
    if not os.path.isdir(folder):
        os.makedirs(folder, exist_ok=True)
        _safe_output(job)  # again, now that the folders exist
    write_atomic(out, lambda stream: stream.write(data), binary=True)


def _run_job(job: Job, pipeline: Pipeline, options: Mapping[str, Any],
             cache: dict[str, ConstraintSet]) -> FileResult:
    start = time.perf_counter()
    marks = [start]
    try:
        if not options.get("overwrite", False) and os.path.lexists(job.output):
            return FileResult(job.path, SKIPPED, _exists_reason(job.output))
        cset = _cached_constraints(job, cache)
        columns = options.get("columns")
        loaded, resolved = load(job.source, job.source_name, cset, options=read_options(
            job.source, columns=tuple(columns) if columns else None,
            orientation=options.get("orientation"),
            normalize=options.get("normalize", False)))
        trajectory = loaded.trajectory
        marks.append(time.perf_counter())
        state = run(pipeline, trajectory, resolved, trajectory_name=job.source_name,
                    constraints_name=job.constraints_name)
        marks.append(time.perf_counter())
        _write_output(job, render(state, loaded, options.get("precision")))
        marks.append(time.perf_counter())
    except LaptrajError as exc:
        return _failed(job, exc, start)
    except OSError as exc:
        names = {job.source: job.source_name, job.constraints: job.constraints_name}
        name = getattr(exc, "filename", None) or job.source
        name = names.get(name) or name
        return _failed(job, f"cannot access {name}: {exc.strerror or exc}", start)
    except Exception as exc:  # one bad file never stops the others
        return _failed(job, f"unexpected {type(exc).__name__}: {_one_line(exc)}", start)
    read, compute, write = np.diff(marks)
    return FileResult(job.path, DONE, None, marks[-1] - start, _constraint_error(state),
                      float(read), float(compute), float(write), state.reports)


def _put(stream: IO[str], text: str) -> None:
    stream.write(text)


def _safe_output(job: Job) -> str:
    if not job.output_root:
        return job.output
    rel = os.path.relpath(job.output, job.output_root).replace(os.sep, "/")
    return output_path(job.output_root, rel, root_real=_real_root(job.output_root))


@functools.lru_cache(maxsize=16)
def _real_root(output_root: str) -> str:
    """The resolved output folder, once per chunk of work (a batch locks it while it runs;
    the entry points clear this cache, so a later batch resolves the folder anew)."""
    return os.path.realpath(output_root)


def _failed(job: Job, exc: BaseException | str, start: float) -> FileResult:
    reason = exc if isinstance(exc, str) else _one_line(exc)
    if not reason.startswith(job.source_name):
        reason = f"{job.source_name}: {reason}"
    return FileResult(job.path, FAILED, reason, time.perf_counter() - start)


def process_file(
    source: str,
    output: str,
    constraints: str | None = None,
    config: Mapping[str, Any] | None = None,
    *,
    output_root: str | None = None,
    precision: int | None = None,
    overwrite: bool = False,
    source_name: str | None = None,
    constraints_name: str | None = None,
    path: str | None = None,
    orientation: Any = None,
    normalize: bool = False,
) -> FileResult:
    """Read one trajectory, run the pipeline, write the result atomically.

    Parameters
    ----------
    source : str
        Input trajectory (CSV or YAML, by extension).
    output : str
        Output file; its extension is expected to match the input's format.
    constraints : str, optional
        Constraints file (YAML, or CSV by extension); None for none.
    config : dict, optional
        Plain pipeline config (``{"stages": [...], "<stage>": {...}}``, as
        :meth:`Pipeline.describe` returns); default ``align,laplace,arap``.
    output_root : str, optional
        When given, ``output`` must lie inside this folder.
    precision : int, optional
        Significant digits of the written numbers (default: exact).
    overwrite : bool
        Replace an existing output (else the file is skipped).
    source_name, constraints_name : str, optional
        How messages name the files (default: the paths).
    path : str, optional
        The record's name (default: ``source``).
    orientation, normalize
        The pose options, as :func:`laptraj.job.read_options` takes them.

    Returns
    -------
    FileResult
        Never raises for a bad file: the failure is in the record.
    """
    job = Job(
        path=path or source,
        source=os.path.abspath(source),
        output=os.path.abspath(output),
        constraints=os.path.abspath(constraints) if constraints else None,
        source_name=source_name or source,
        constraints_name=constraints_name or constraints,
        output_root=os.path.abspath(output_root) if output_root else "",
    )
    try:
        pipeline = pipeline_for(dict(config or {}))
    except LaptrajError as exc:
        return _failed(job, exc, time.perf_counter())
    options = {"precision": precision, "overwrite": overwrite, "orientation": orientation,
               "normalize": normalize}
    _real_root.cache_clear()
    return _run_job(job, pipeline, options, {})


def process_chunk(jobs: Sequence[Job | tuple], config: Mapping[str, Any],
                  options: Mapping[str, Any]) -> list[FileResult]:
    """Process several files with one pipeline (the unit of work sent to a worker).

    Parameters
    ----------
    jobs : sequence of Job (or tuples of its fields)
    config : dict
        Plain pipeline config; the pipeline is built once per process.
    options : dict
        ``precision`` (int or None), ``overwrite`` (bool) and the pose
        options ``orientation`` and ``normalize`` (as
        :func:`laptraj.job.read_options` takes them). A constraints file
        shared by several jobs of the chunk is read once.

    Returns
    -------
    list of FileResult
        One per job, in order.
    """
    todo = [j if isinstance(j, Job) else Job(*j) for j in jobs]
    # Many files in one process: pyarrow's C number formatting pays for its import.
    prefer_arrow()
    try:
        pipeline = pipeline_for(config)
    except LaptrajError as exc:
        return [_failed(j, exc, time.perf_counter()) for j in todo]
    cache: dict[str, ConstraintSet] = {}
    _real_root.cache_clear()
    return [_run_job(j, pipeline, options, cache) for j in todo]
