"""Batch processing: one pipeline over a folder of trajectory files.

The work is split in four steps, each usable on its own:

1. :func:`discover` lists the trajectory files of a folder (``*.csv``,
   ``*.yaml``, ``*.yml``, ``*.npy``, ``*.npz``, ``*.parquet``; subfolders
   with ``recursive=True``). Hidden files and folders (names starting with ``.``), constraint files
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

Modules: :mod:`.records` (jobs, results, plan, report), :mod:`.paths`
(path safety), :mod:`.planning` (discovery, constraints, resume),
:mod:`.work` (the per-file work in a worker), :mod:`.executors` (inline,
processes, Dask) and :mod:`.run` (:func:`run_batch`, the summary).
"""

from laptraj.batch.executors import (
    DASK_MISSING,
    InlineExecutor,
    default_chunk_size,
    open_executor,
    run_jobs,
)
from laptraj.batch.paths import (
    check_folders,
    is_inside,
    output_path,
)
from laptraj.batch.planning import (
    CONSTRAINT_SUFFIXES,
    TRAJECTORY_SUFFIXES,
    constraints_beside,
    discover,
    is_constraints_name,
    plan,
)
from laptraj.batch.records import (
    DONE,
    FAILED,
    SKIPPED,
    STATUSES,
    BatchReport,
    FileResult,
    Job,
    Plan,
)
from laptraj.batch.run import (
    run_batch,
    summary,
    write_summary,
)
from laptraj.batch.work import (
    pipeline_for,
    process_chunk,
    process_file,
)

__all__ = [
    "BatchReport",
    "CONSTRAINT_SUFFIXES",
    "DASK_MISSING",
    "DONE",
    "FAILED",
    "FileResult",
    "InlineExecutor",
    "Job",
    "Plan",
    "SKIPPED",
    "STATUSES",
    "TRAJECTORY_SUFFIXES",
    "check_folders",
    "constraints_beside",
    "default_chunk_size",
    "discover",
    "is_constraints_name",
    "is_inside",
    "open_executor",
    "output_path",
    "pipeline_for",
    "plan",
    "process_chunk",
    "process_file",
    "run_batch",
    "run_jobs",
    "summary",
    "write_summary",
]
