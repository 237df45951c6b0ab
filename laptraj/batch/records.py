"""What a batch is made of: jobs, per-file results, the plan and the report.

Plain, picklable records: a :class:`Job` is sent to a worker, a
:class:`FileResult` comes back; :class:`Plan` is what
:func:`~laptraj.batch.plan` decided before running anything,
:class:`BatchReport` what :func:`~laptraj.batch.run_batch` returns.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from laptraj.report import StageReport, converged

DONE, SKIPPED, FAILED = "done", "skipped", "failed"
STATUSES: tuple[str, ...] = (DONE, SKIPPED, FAILED)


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
    stages : tuple of StageReport
        What each stage did (figures, time, warnings) for a file that was done.
    """

    path: str
    status: str
    reason: str | None = None
    seconds: float = 0.0
    constraint_error: float | None = None
    read_seconds: float = 0.0
    compute_seconds: float = 0.0
    write_seconds: float = 0.0
    stages: tuple[StageReport, ...] = ()

    @property
    def converged(self) -> bool | None:
        """Whether every iterative stage converged (None: none ran, or not done)."""
        return converged(self.stages)

    def not_converged(self) -> str | None:
        """One line naming the stages that did not converge and why (None if all did)."""
        if self.converged is not False:
            return None
        stopped = [f"{r.stage}: {r.figures.get('stop', 'not converged')}" for r in self.stages
                   if r.figures.get("converged") is False]
        return f"{self.path} ({'; '.join(stopped)})"

    def record(self) -> dict[str, Any]:
        """The JSON record of the file (see :func:`summary`)."""
        error = self.constraint_error
        return {
            "path": self.path,
            "status": self.status,
            "reason": self.reason,
            "seconds": self.seconds,
            "constraint_error": error if error is not None and math.isfinite(error) else None,
            "converged": self.converged,
            "stages": [r.as_dict() for r in self.stages],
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
    unit : str
        What the results are about: ``files``, or ``episodes`` for a dataset.
    """

    results: tuple[FileResult, ...]
    seconds: float
    workers: int
    unit: str = "files"

    def count(self, status: str) -> int:
        """Number of files with ``status``."""
        return sum(1 for r in self.results if r.status == status)

    @property
    def failures(self) -> tuple[FileResult, ...]:
        """The failed files, in discovery order."""
        return tuple(r for r in self.results if r.status == FAILED)


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__
