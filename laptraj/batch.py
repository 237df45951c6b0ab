"""Batch processing: one pipeline over a folder of trajectory files.

The work is split in four steps, each usable on its own:

1. :func:`discover` lists the trajectory files of a folder (``*.csv``,
   ``*.yaml``, ``*.yml``; subfolders with ``recursive=True``). Hidden files
   and folders (names starting with ``.``), constraint files
   (``*.constraints.yaml|yml|csv``) and the explicitly excluded files (the
   pipeline file, a shared constraints file) are left out. Symbolic links to
   folders are not followed.
2. :func:`plan` pairs every file with its constraints and its output path:
   ``<stem>.constraints.yaml`` (or ``.yml``, ``.csv``) beside the file wins,
   else the shared constraints file; a file with neither is an error for
   that file ("no constraints: ...") when the pipeline has a stage that
   needs constraints. Existing outputs are skipped unless ``overwrite``.
3. :func:`run_jobs` sends the files, in chunks, to an
   :class:`concurrent.futures.Executor`: :class:`InlineExecutor` (one
   worker, in this process), a :class:`~concurrent.futures.ProcessPoolExecutor`
   or the executor of a Dask ``distributed.Client`` (:func:`open_executor`).
   Every chunk runs :func:`process_chunk`, a module-level function of plain
   arguments that builds the pipeline once and calls the per-file work of
   :func:`process_file` for each file.
4. :func:`summary` turns the per-file :class:`FileResult` records into plain
   data (the ``--summary`` JSON of ``laptraj batch``).

:func:`run_batch` chains them. Path safety: the output folder must not be
the input folder, lie inside it or contain it; every output path is the
input's relative path under the output folder, and is refused when it would
leave the output folder (``..``, an absolute path, a symbolic link to a
folder outside it). An input file or constraints file that is a symbolic
link to a file outside the input folder is refused. Outputs are written
atomically (:func:`laptraj.io.write_atomic`), so an interrupted run leaves
no partial output and a re-run resumes where it stopped.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import dataclasses
import io
import json
import math
import os
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from typing import IO, Any

import numpy as np

from laptraj.constraints import ConstraintSet, empty, read_constraints, resolve
from laptraj.errors import InputError, LaptrajError
from laptraj.io import (
    format_from_name,
    read_trajectory,
    write_atomic,
    write_table,
    write_trajectory,
)
from laptraj.pipeline import Pipeline, build_pipeline, result_trajectory, run_pipeline

#: File name endings of trajectory files.
TRAJECTORY_SUFFIXES: tuple[str, ...] = (".csv", ".yaml", ".yml")
#: Endings of a constraints file beside a trajectory (two present is an error).
CONSTRAINT_SUFFIXES: tuple[str, ...] = (".constraints.yaml", ".constraints.yml",
                                        ".constraints.csv")

DONE, SKIPPED, FAILED = "done", "skipped", "failed"
STATUSES: tuple[str, ...] = (DONE, SKIPPED, FAILED)

_PIPELINES: dict[str, Pipeline] = {}


@dataclasses.dataclass(frozen=True)
class Job:
    """One file to process, as plain strings (picklable, sent to workers).

    Attributes
    ----------
    path : str
        The input's path relative to the input folder, ``/``-separated; also
        its output's path relative to the output folder.
    source : str
        Absolute path of the input file.
    output : str
        Absolute path of the output file.
    constraints : str or None
        Absolute path of the constraints file (None: no constraints).
    source_name : str
        How messages name the input (the path as the user wrote it).
    constraints_name : str or None
        How messages name the constraints file.
    output_root : str
        Absolute path of the output folder (outputs must stay inside it).
    """

    path: str
    source: str
    output: str
    constraints: str | None
    source_name: str
    constraints_name: str | None
    output_root: str


@dataclasses.dataclass(frozen=True)
class FileResult:
    """What happened to one file.

    Attributes
    ----------
    path : str
        Relative path of the input (and output), ``/``-separated.
    status : {"done", "skipped", "failed"}
    reason : str or None
        One line: why the file was skipped or failed (None when done).
    seconds : float
        Wall time spent on the file by its worker (reading, computing, writing).
    constraint_error : float or None
        Largest Euclidean distance between a constrained sample of the result
        and its target (about 1e-15 for hard constraints; the trade-off for
        soft ones); None when not computed.
    read_seconds, compute_seconds, write_seconds : float
        ``seconds`` split into reading the inputs, running the pipeline and
        formatting and writing the output.
    """

    path: str
    status: str
    reason: str | None = None
    seconds: float = 0.0
    constraint_error: float | None = None
    read_seconds: float = 0.0
    compute_seconds: float = 0.0
    write_seconds: float = 0.0

    def record(self) -> dict[str, Any]:
        """The JSON record of the file (see :func:`summary`)."""
        error = self.constraint_error
        return {
            "path": self.path,
            "status": self.status,
            "reason": self.reason,
            "seconds": self.seconds,
            "constraint_error": error if error is not None and math.isfinite(error) else None,
        }


@dataclasses.dataclass(frozen=True)
class Plan:
    """The files of a batch: what to run and what was decided up front.

    Attributes
    ----------
    paths : tuple of str
        Every discovered file (relative paths, sorted).
    jobs : tuple of Job
        The files to process.
    decided : tuple of FileResult
        Files skipped (existing output) or failed (no constraints, unsafe
        path) without running anything.
    """

    paths: tuple[str, ...]
    jobs: tuple[Job, ...]
    decided: tuple[FileResult, ...]


@dataclasses.dataclass(frozen=True)
class BatchReport:
    """The outcome of :func:`run_batch`.

    Attributes
    ----------
    results : tuple of FileResult
        One per discovered file, in discovery order.
    seconds : float
        Wall time of the whole run.
    workers : int
        Number of parallel workers used.
    """

    results: tuple[FileResult, ...]
    seconds: float
    workers: int

    def count(self, status: str) -> int:
        """Number of files with ``status``."""
        return sum(1 for r in self.results if r.status == status)

    @property
    def failures(self) -> tuple[FileResult, ...]:
        """The failed files, in discovery order."""
        return tuple(r for r in self.results if r.status == FAILED)


# ------------------------------------------------------------------ folders


def _inside(path: str, root: str) -> bool:
    """Whether the resolved ``path`` is ``root`` or below it (both resolved)."""
    return path == root or path.startswith(root.rstrip(os.sep) + os.sep)


def is_inside(path: str, folder: str) -> bool:
    """Whether ``path`` is ``folder`` or lies below it, after resolving links."""
    return _inside(os.path.realpath(path), os.path.realpath(folder))


def check_folders(input_dir: str, output_dir: str) -> None:
    """Refuse an input folder that is missing, or output/input folders that overlap.

    Raises
    ------
    InputError
        The input is not a folder, the output exists but is not a folder, or
        the output folder is the input folder, lies inside it, or contains it.
    """
    if not os.path.isdir(input_dir):
        what = "does not exist" if not os.path.lexists(input_dir) else "is not a folder"
        raise InputError(f"{input_dir}: the input folder {what}")
    if os.path.lexists(output_dir) and not os.path.isdir(output_dir):
        raise InputError(f"{output_dir}: the output exists and is not a folder")
    in_real, out_real = os.path.realpath(input_dir), os.path.realpath(output_dir)
    if in_real == out_real:
        raise InputError(f"{output_dir}: the output folder is the input folder; "
                         "choose another output folder")
    if _inside(out_real, in_real):
        raise InputError(f"{output_dir}: the output folder is inside the input folder "
                         f"{input_dir}; choose a folder outside it")
    if _inside(in_real, out_real):
        raise InputError(f"{output_dir}: the output folder contains the input folder "
                         f"{input_dir}; choose a folder outside it")


def is_constraints_name(name: str) -> bool:
    """Whether a file name is a constraints file (``*.constraints.yaml|yml|csv``)."""
    return name.lower().endswith(CONSTRAINT_SUFFIXES)


def _is_candidate(name: str) -> bool:
    lower = name.lower()
    return (not name.startswith(".") and lower.endswith(TRAJECTORY_SUFFIXES)
            and not is_constraints_name(name))


def discover(input_dir: str, *, recursive: bool = False,
             exclude: Iterable[str] = ()) -> list[str]:
    """The trajectory files of a folder, as sorted relative ``/``-separated paths.

    Parameters
    ----------
    input_dir : str
    recursive : bool
        Descend into subfolders (hidden folders and links to folders are not
        entered).
    exclude : iterable of str
        Files to leave out (compared after resolving links), e.g. the
        pipeline file and a shared constraints file.

    Returns
    -------
    list of str
        Paths relative to ``input_dir``, sorted. Symbolic links to files are
        listed (:func:`plan` checks where they point).
    """
    excluded = {os.path.realpath(p) for p in exclude if p}
    # A file resolves to an excluded one only if it has the same name or is a link.
    excluded_names = {os.path.basename(p) for p in excluded}
    found = []
    for folder, dirs, files in os.walk(input_dir, followlinks=False):
        dirs[:] = sorted(d for d in dirs if not d.startswith(".")) if recursive else []
        rel_folder = os.path.relpath(folder, input_dir)
        for name in files:
            if not _is_candidate(name):
                continue
            full = os.path.join(folder, name)
            if (name in excluded_names or os.path.islink(full)) and \
                    os.path.realpath(full) in excluded:
                continue
            rel = name if rel_folder == os.curdir else os.path.join(rel_folder, name)
            found.append(rel.replace(os.sep, "/"))
    return sorted(found)


def constraints_beside(source: str) -> str | None:
    """The ``<stem>.constraints.yaml|yml|csv`` file beside a trajectory, if any.

    Raises
    ------
    InputError
        When more than one of them exists (which one is meant is unclear).
    """
    folder, name = os.path.split(source)
    stem = os.path.splitext(name)[0]
    present = [os.path.join(folder, stem + s) for s in CONSTRAINT_SUFFIXES
               if os.path.lexists(os.path.join(folder, stem + s))]
    if len(present) > 1:
        names = " and ".join(os.path.basename(p) for p in present)
        raise InputError(f"{source}: ambiguous constraints: both {names} exist beside it")
    return present[0] if present else None


def output_path(output_root: str, path: str, *, root_real: str | None = None) -> str:
    """The output file for a relative input path, refusing any escape.

    Parameters
    ----------
    output_root : str
        The output folder.
    path : str
        Relative ``/``-separated path.
    root_real : str, optional
        ``os.path.realpath(output_root)``, if already known.

    Raises
    ------
    InputError
        ``path`` is absolute or contains ``..``, or an existing folder on the
        way (or an existing output that is a link) resolves outside the output
        folder.
    """
    parts = path.split("/")
    if os.path.isabs(path) or path.startswith(("/", "\\")) or any(
            p in ("", ".", "..") for p in parts):
        raise InputError(f"{path}: unsafe output path (absolute, empty or with '..')")
    root_real = root_real or os.path.realpath(output_root)
    out = os.path.join(output_root, *parts)
    # The deepest existing folder on the way must resolve inside the output
    # folder: a link to a folder elsewhere would carry the write out of it.
    probe = os.path.dirname(out)
    while not os.path.lexists(probe) and len(probe) > len(output_root):
        probe = os.path.dirname(probe)
    probe_real = root_real if probe == output_root else os.path.realpath(probe)
    if not _inside(probe_real, root_real):
        raise InputError(f"{out}: refusing to write outside the output folder "
                         f"{output_root} (a symbolic link leads elsewhere)")
    if os.path.islink(out) and not _inside(os.path.realpath(out), root_real):
        raise InputError(f"{out}: the existing output is a symbolic link to "
                         f"{os.path.realpath(out)}, outside the output folder")
    return out


def _check_input_link(path: str, name: str, input_real: str) -> None:
    if os.path.islink(path):
        target = os.path.realpath(path)
        if not _inside(target, input_real):
            raise InputError(f"{name}: is a symbolic link to {target}, outside the input "
                             "folder; refusing to read it")


def plan(
    input_dir: str,
    output_dir: str,
    *,
    shared_constraints: str | None = None,
    recursive: bool = False,
    overwrite: bool = False,
    exclude: Iterable[str] = (),
    needs_constraints: bool = True,
) -> Plan:
    """Discover the files and decide, for each, its constraints and output.

    Parameters
    ----------
    input_dir, output_dir : str
        The folders (checked by :func:`check_folders`).
    shared_constraints : str, optional
        Constraints for every file without its own ``<stem>.constraints.*``.
    recursive : bool
    overwrite : bool
        Replace existing outputs (else they are skipped).
    exclude : iterable of str
        More files to leave out of discovery (the pipeline file).
    needs_constraints : bool
        Whether the pipeline needs constraints; when False a file without
        any runs with none.

    Raises
    ------
    InputError
        Bad folders, or no trajectory file found.
    """
    check_folders(input_dir, output_dir)
    exclude = [*exclude, shared_constraints] if shared_constraints else list(exclude)
    paths = discover(input_dir, recursive=recursive, exclude=exclude)
    if not paths:
        hint = "" if recursive else " (use --recursive to search subfolders)"
        raise InputError(f"{input_dir}: no trajectory files (*.csv, *.yaml, *.yml) found{hint}")
    input_real = os.path.realpath(input_dir)
    output_root = os.path.abspath(output_dir)
    root_real = os.path.realpath(output_root)
    shared_abs = os.path.abspath(shared_constraints) if shared_constraints else None
    jobs: list[Job] = []
    decided: list[FileResult] = []
    for path in paths:
        name = os.path.join(input_dir, *path.split("/"))
        try:
            _check_input_link(name, name, input_real)
            if not os.path.isfile(name):
                raise InputError(f"{name}: cannot read it (a broken link or not a file)")
            beside = constraints_beside(name)
            cpath: str | None
            cname: str | None
            if beside is not None:
                _check_input_link(beside, beside, input_real)
                cpath, cname = os.path.abspath(beside), beside
            elif shared_abs is not None:
                cpath, cname = shared_abs, shared_constraints
            elif needs_constraints:
                stem = os.path.splitext(os.path.basename(name))[0]
                raise InputError(f"{name}: no constraints: expected {stem}.constraints.yaml "
                                 "beside it or a shared -c file")
            else:
                cpath = cname = None
            out = output_path(output_root, path, root_real=root_real)
        except InputError as exc:
            decided.append(FileResult(path, FAILED, _one_line(exc)))
            continue
        if not overwrite and os.path.lexists(out):
            decided.append(FileResult(path, SKIPPED, _exists_reason(out, output_dir, path)))
            continue
        jobs.append(Job(path, os.path.abspath(name), out, cpath, name, cname, output_root))
    return Plan(tuple(paths), tuple(jobs), tuple(decided))


def _exists_reason(out: str, output_dir: str | None = None, path: str | None = None) -> str:
    shown = os.path.join(output_dir, *path.split("/")) if output_dir and path else out
    return f"{shown}: the output exists (use --overwrite to replace it)"


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


# -------------------------------------------------------------- per file


def pipeline_for(config: Mapping[str, Any]) -> Pipeline:
    """The pipeline of a plain config dict, built once per process and config."""
    key = json.dumps(config, sort_keys=True, default=str)
    pipeline = _PIPELINES.get(key)
    if pipeline is None:
        pipeline = _PIPELINES[key] = build_pipeline(config)
    return pipeline


def _read_text(path: str, name: str) -> str:
    try:
        with open(path, encoding="utf-8-sig", newline="") as stream:
            return stream.read()
    except UnicodeDecodeError:
        raise InputError(f"{name}: not UTF-8 text") from None
    except IsADirectoryError:
        raise InputError(f"{name}: is a folder, expected a file") from None


def _load_constraints(path: str, name: str) -> ConstraintSet:
    fmt = "csv" if path.lower().endswith(".csv") else "yaml"
    return read_constraints(io.StringIO(_read_text(path, name)), name, fmt)


def _render(state, trajectory, fmt: str, precision: int | None) -> str:
    buffer = io.StringIO()
    if state.timed is not None:
        header, table = state.timed.columns(list(trajectory.coordinate_columns))
        write_table(buffer, header, table, fmt, precision, times_key="t")
    else:
        write_trajectory(buffer, result_trajectory(state, trajectory), fmt, precision)
    return buffer.getvalue()


def _constraint_error(state) -> float | None:
    if len(state.indices) == 0:
        return None
    gap = np.linalg.norm(state.points[state.indices] - state.targets, axis=1)
    value = float(gap.max())
    return value if math.isfinite(value) else None


def _run_job(job: Job, pipeline: Pipeline, options: Mapping[str, Any],
             cache: dict[str, ConstraintSet]) -> FileResult:
    start = time.perf_counter()
    marks = [start]
    try:
        if not options.get("overwrite", False) and os.path.lexists(job.output):
            return FileResult(job.path, SKIPPED, _exists_reason(job.output))
        fmt = format_from_name(job.source)
        trajectory = read_trajectory(io.StringIO(_read_text(job.source, job.source_name)),
                                     job.source_name, fmt)
        if job.constraints is None:
            cset = empty()
        elif job.constraints in cache:
            cset = cache[job.constraints]
        else:
            cset = cache[job.constraints] = _load_constraints(
                job.constraints, job.constraints_name or job.constraints)
        resolved = resolve(cset, trajectory)
        marks.append(time.perf_counter())
        state = run_pipeline(pipeline, trajectory, resolved)
        marks.append(time.perf_counter())
        text = _render(state, trajectory, fmt, options.get("precision"))
        out = _safe_output(job)
        folder = os.path.dirname(out)
        if not os.path.isdir(folder):
            os.makedirs(folder, exist_ok=True)
            _safe_output(job)  # again, now that the folders exist
        write_atomic(out, lambda stream: _put(stream, text))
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
                      float(read), float(compute), float(write))


def _put(stream: IO[str], text: str) -> None:
    stream.write(text)


def _safe_output(job: Job) -> str:
    if not job.output_root:
        return job.output
    rel = os.path.relpath(job.output, job.output_root).replace(os.sep, "/")
    return output_path(job.output_root, rel)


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
        :meth:`Pipeline.describe` returns); default ``align,laplace``.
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
    return _run_job(job, pipeline, {"precision": precision, "overwrite": overwrite}, {})


def process_chunk(jobs: Sequence[Job | tuple], config: Mapping[str, Any],
                  options: Mapping[str, Any]) -> list[FileResult]:
    """Process several files with one pipeline (the unit of work sent to a worker).

    Parameters
    ----------
    jobs : sequence of Job (or tuples of its fields)
    config : dict
        Plain pipeline config; the pipeline is built once per process.
    options : dict
        ``precision`` (int or None) and ``overwrite`` (bool). A constraints
        file shared by several jobs of the chunk is read once.

    Returns
    -------
    list of FileResult
        One per job, in order.
    """
    todo = [j if isinstance(j, Job) else Job(*j) for j in jobs]
    try:
        pipeline = pipeline_for(config)
    except LaptrajError as exc:
        return [_failed(j, exc, time.perf_counter()) for j in todo]
    cache: dict[str, ConstraintSet] = {}
    return [_run_job(j, pipeline, options, cache) for j in todo]


# ------------------------------------------------------------- executors


class InlineExecutor(cf.Executor):
    """An executor that runs every call at once, in this process (one worker)."""

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> cf.Future:
        """Run ``fn(*args, **kwargs)`` now; return a finished future."""
        future: cf.Future = cf.Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except Exception as exc:
            future.set_exception(exc)
        return future


DASK_MISSING = ("a Dask scheduler needs the optional Dask support: "
                "install it with pip install 'laptraj[dask]'")


@contextlib.contextmanager
def open_executor(workers: int | None = None,
                  scheduler: str | None = None) -> Iterator[tuple[cf.Executor, int]]:
    """An executor and its number of parallel workers, closed on exit.

    Parameters
    ----------
    workers : int, optional
        Local worker processes (default: the number of CPUs). One worker
        runs in this process, without a pool.
    scheduler : str, optional
        Address of a Dask distributed scheduler (``tcp://host:8786``); the
        work goes to its workers instead (needs ``laptraj[dask]``; the input
        and output folders must be reachable there under the same paths).

    Yields
    ------
    (executor, workers) : (concurrent.futures.Executor, int)

    Raises
    ------
    InputError
        Dask is not installed, or the scheduler cannot be reached.
    """
    if scheduler:
        try:
            import distributed
        except ImportError:
            raise InputError(DASK_MISSING) from None
        try:
            client = distributed.Client(scheduler, timeout="10s", set_as_default=False)
        except Exception as exc:
            raise InputError(f"cannot connect to the Dask scheduler at {scheduler}: "
                             f"{_one_line(exc)}") from None
        try:
            threads = sum(client.nthreads().values())
            yield client.get_executor(pure=False), max(1, threads)
        finally:
            client.close()
        return
    n = workers or os.cpu_count() or 1
    if n < 1:
        raise InputError(f"workers must be at least 1, got {n}")
    if n == 1:
        yield InlineExecutor(), 1
        return
    pool = cf.ProcessPoolExecutor(max_workers=n)
    try:
        yield pool, n
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def default_chunk_size(files: int, workers: int) -> int:
    """Files per unit of work: about 16 units per worker, at most 32 files each.

    Small enough to balance the load at the end of a run, large enough that
    sending work (pickling, a round trip) costs little beside the files.
    """
    return max(1, min(32, math.ceil(files / (16 * max(1, workers)))))


def run_jobs(
    jobs: Sequence[Job],
    config: Mapping[str, Any],
    options: Mapping[str, Any],
    executor: cf.Executor,
    *,
    workers: int = 1,
    chunk_size: int | None = None,
    on_results: Callable[[list[FileResult]], None] | None = None,
) -> list[FileResult]:
    """Run jobs in chunks on an executor, a bounded number in flight.

    Parameters
    ----------
    jobs : sequence of Job
    config : dict
        Plain pipeline config (see :func:`process_chunk`).
    options : dict
        See :func:`process_chunk`.
    executor : concurrent.futures.Executor
        Its ``submit`` must accept a module-level function and plain
        arguments (a process pool, a Dask client executor, ...).
    workers : int
        Parallel workers behind the executor (sets chunking and how many
        chunks are in flight).
    chunk_size : int, optional
        Files per chunk (default: :func:`default_chunk_size`).
    on_results : callable, optional
        Called in this process with each finished chunk's results.

    Returns
    -------
    list of FileResult
        One per job, in the jobs' order. A chunk whose worker died is
        reported as failed for each of its files.
    """
    jobs = list(jobs)
    size = chunk_size or default_chunk_size(len(jobs), workers)
    chunks = [jobs[i:i + size] for i in range(0, len(jobs), size)]
    queue = iter(range(len(chunks)))
    pending: dict[cf.Future, int] = {}
    results: dict[int, list[FileResult]] = {}
    config, options = dict(config), dict(options)

    def fill() -> None:
        while len(pending) < 2 * max(1, workers) + 1:
            k = next(queue, None)
            if k is None:
                return
            pending[executor.submit(process_chunk, chunks[k], config, options)] = k

    try:
        fill()
        while pending:
            done, _ = cf.wait(list(pending), return_when=cf.FIRST_COMPLETED)
            for future in done:
                k = pending.pop(future)
                try:
                    chunk_results = future.result()
                except Exception as exc:
                    reason = f"the worker failed: {_one_line(exc)}"
                    chunk_results = [FileResult(j.path, FAILED, f"{j.source_name}: {reason}")
                                     for j in chunks[k]]
                results[k] = chunk_results
                if on_results is not None:
                    on_results(chunk_results)
            fill()
    except BaseException:
        for future in pending:
            future.cancel()
        raise
    return [r for k in range(len(chunks)) for r in results[k]]


# ----------------------------------------------------------------- a batch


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
        The pipeline (default ``align,laplace``); validated here, once.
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
    if shared_constraints is not None:
        _load_constraints(shared_constraints, shared_constraints)  # fail early, once
    the_plan = plan(
        input_dir, output_dir,
        shared_constraints=shared_constraints,
        recursive=recursive,
        overwrite=overwrite,
        exclude=exclude,
        needs_constraints=any(stage.needs_constraints for stage, _ in pipeline.steps),
    )
    if on_start is not None:
        on_start(len(the_plan.paths))
    if on_results is not None and the_plan.decided:
        on_results(list(the_plan.decided))
    ran: list[FileResult] = []
    used = 0
    if the_plan.jobs:
        options = {"precision": precision, "overwrite": overwrite}
        with open_executor(workers, scheduler) as (executor, used):
            os.makedirs(output_dir, exist_ok=True)
            ran = run_jobs(the_plan.jobs, plain, options, executor, workers=used,
                           chunk_size=chunk_size, on_results=on_results)
    by_path = {r.path: r for r in (*the_plan.decided, *ran)}
    results = tuple(by_path[p] for p in the_plan.paths)
    return BatchReport(results, time.perf_counter() - start, used)


def summary(report: BatchReport, **about: Any) -> dict[str, Any]:
    """The report as plain, JSON-ready data.

    Keys: the ``about`` items (e.g. ``input``, ``output``, ``pipeline``,
    ``scheduler``), ``workers``, ``totals`` (``files``, ``done``,
    ``skipped``, ``failed``, ``seconds``: wall time) and ``files``: one
    record per file with ``path``, ``status``, ``reason``, ``seconds`` and
    ``constraint_error`` (see :class:`FileResult`).
    """
    totals: dict[str, Any] = {"files": len(report.results)}
    totals.update({status: report.count(status) for status in STATUSES})
    totals["seconds"] = report.seconds
    return {**about, "workers": report.workers, "totals": totals,
            "files": [r.record() for r in report.results]}


def write_summary(path: str, data: Mapping[str, Any]) -> None:
    """Write :func:`summary` data as strict JSON (no NaN), atomically."""
    text = json.dumps(data, indent=2, allow_nan=False) + "\n"
    write_atomic(path, lambda stream: _put(stream, text))
