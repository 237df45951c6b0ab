"""Executors for a batch: in this process, a local process pool, or Dask.

:func:`open_executor` returns a :class:`concurrent.futures.Executor`:
:class:`InlineExecutor` (one worker, no pool), a
:class:`~concurrent.futures.ProcessPoolExecutor` or the executor of a Dask
``distributed.Client`` (imported only then). :func:`run_jobs` sends the
jobs to it in chunks, a bounded number in flight.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import math
import os
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

from laptraj.batch.records import FAILED, FileResult, Job, _one_line
from laptraj.batch.work import process_chunk
from laptraj.errors import InputError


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


def _check_scheduler_address(address: str) -> None:
    """Refuse a malformed scheduler address before a Client is made.

    A Client that fails on a malformed address prints a traceback from its
    finalizer 20 s later; an address checked first fails cleanly.
    """
    import re

    from distributed.comm import parse_address, parse_host_port
    from distributed.comm.registry import get_backend

    try:
        protocol, location = parse_address(address)
        get_backend(protocol)
        if protocol not in ("tcp", "tls", "ws", "wss", "ucx"):
            raise ValueError(f"a {protocol}:// address cannot be reached from here")
        host, _ = parse_host_port(location)
        if not re.fullmatch(r"[A-Za-z0-9._\-]+|\[[0-9A-Fa-f:.]+\]|[0-9A-Fa-f:.]+", host):
            raise ValueError(f"not a host name: {host!r}")
    except (ValueError, TypeError) as exc:
        raise InputError(f"{address}: not a Dask scheduler address ({_one_line(exc)}); "
                         "expected one such as tcp://host:8786") from None


def exit_with_parent(parent: int, interval: float = 0.25) -> None:
    """Worker initializer: end this worker soon after its parent process dies.

    A pool's workers block on a pipe from the parent; when the parent is
    killed (``kill -9``) they would wait forever, reparented to init. A
    daemon thread polls the parent id and exits the worker (removing its
    temporary files) once the parent is gone.
    """
    import threading

    from laptraj.io.atomic import forget_temporaries

    forget_temporaries()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(interval)
        from laptraj.io.atomic import cleanup_temporaries

        cleanup_temporaries()
        os._exit(1)

    threading.Thread(target=watch, name="laptraj-exit-with-parent", daemon=True).start()


@contextlib.contextmanager
def open_executor(workers: int | None = None, scheduler: str | None = None, *,
                  tasks: int | None = None) -> Iterator[tuple[cf.Executor, int]]:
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
    tasks : int, optional
        The number of files (or other units of work) to do: never more local
        workers than that (``--workers 100000`` on three files starts three
        worker processes, not a hundred thousand).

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
        _check_scheduler_address(scheduler)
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
    if tasks is not None:
        n = max(1, min(n, tasks))
    if n == 1:
        yield InlineExecutor(), 1
        return
    pool = cf.ProcessPoolExecutor(max_workers=n, initializer=exit_with_parent,
                                  initargs=(os.getpid(),))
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
