"""A batch over a LeRobot v3 dataset: every episode edited, a new dataset written whole.

:func:`run_dataset` checks the dataset (:func:`laptraj.io.lerobot.open_dataset`),
pairs every episode with its constraints (``episode_000003.constraints.yaml``,
``.yml`` or ``.csv`` in the dataset folder, else the shared file), and sends
the data files to the executor: :func:`process_data_file` edits the episodes
of one file one by one and writes the file with its row groups and
compression. The new dataset is assembled in a hidden folder beside the
output, every other file copied byte for byte, and moved into place only
when every episode was done: on any failure nothing is written.
"""

from __future__ import annotations

import os
import re
import shutil
import stat
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from laptraj.batch.executors import open_executor
from laptraj.batch.paths import _check_input_link, check_folders
from laptraj.batch.records import DONE, FAILED, SKIPPED, BatchReport, FileResult, _one_line
from laptraj.errors import InputError, LaptrajError
from laptraj.io import lerobot
from laptraj.io.atomic import move_into_place
from laptraj.io.registry import ReadOptions, require
from laptraj.pipeline import Pipeline

#: The record name of an episode (also the stem of its constraints file).
EPISODE_NAME = lerobot.EPISODE_STEM
_CONSTRAINTS = re.compile(r"^episode_(\d+)\.constraints\.(?:yaml|yml|csv)$", re.IGNORECASE)


def _episode_constraints(dataset: lerobot.Dataset) -> dict[int, str]:
    """The episodes' own constraints files in the dataset folder, by episode."""
    found: dict[int, str] = {}
    for name in sorted(os.listdir(dataset.root)):
        match = _CONSTRAINTS.match(name)
        if match is None:
            continue
        path = os.path.join(dataset.root, name)
        episode = int(match.group(1))
        if episode >= dataset.total_episodes:
            raise InputError(f"{path}: episode {episode} is out of range: meta/info.json has "
                             f"total_episodes {dataset.total_episodes}")
        if episode in found:
            raise InputError(f"{path}: ambiguous constraints: {os.path.basename(found[episode])}"
                             f" is for episode {episode} too")
        _check_input_link(path, path, os.path.realpath(dataset.root))
        found[episode] = path
    return found


def process_data_file(source: str, source_name: str, output: str, total_episodes: int,
                      constraints: Mapping[int, tuple[str, str]],
                      shared: tuple[str, str] | None,
                      config: Mapping[str, Any], options: Mapping[str, Any]) -> list[FileResult]:
    """Edit every episode of one data file and write the file (only if all were done).

    Parameters
    ----------
    source, source_name : str
        The data file and how messages name it.
    output : str
        Where the edited file goes (its folder exists).
    total_episodes : int
        Episodes of the dataset (indices outside are an error).
    constraints : mapping of int to (str, str)
        The episodes' own constraints files: (path, how messages name it).
    shared : (str, str) or None
        Constraints of the other episodes (None: none; an error for a
        pipeline that needs them).
    config : dict
        Plain pipeline config.
    options : dict
        ``precision``, ``columns``, ``orientation`` and ``normalize`` (the reader's options).

    Returns
    -------
    list of FileResult
        One per episode of the file, or one for the file when it cannot be
        split into episodes.
    """
    from laptraj.batch.work import _constraint_error, pipeline_for

    start = time.perf_counter()
    try:
        pipeline = pipeline_for(config)
        table, spans, sizes, codec = _read_data_file(source, source_name, total_episodes)
    except LaptrajError as exc:
        return [FileResult(source_name, FAILED, _one_line(exc), time.perf_counter() - start)]
    except OSError as exc:
        return [FileResult(source_name, FAILED, f"{source_name}: cannot read it: "
                           f"{exc.strerror or exc}", time.perf_counter() - start)]
    columns = options.get("columns")
    read_options = ReadOptions(columns=tuple(columns) if columns else None,
                               orientation=options.get("orientation"),
                               normalize=options.get("normalize", False))
    results: list[FileResult] = []
    edited: list[Any] = []
    cache: dict[str, Any] = {}
    for episode, first, stop in spans:
        began = time.perf_counter()
        name = EPISODE_NAME.format(episode)
        where = f"{source_name}: episode {episode}"
        try:
            state, result = _edit_episode(table, first, stop, where, name,
                                          constraints.get(episode, shared), pipeline,
                                          read_options, options.get("precision"), cache)
        except LaptrajError as exc:
            reason = _one_line(exc)
            if not reason.startswith(source_name):
                reason = f"{where}: {reason}"
            results.append(FileResult(name, FAILED, reason, time.perf_counter() - began))
            continue
        except Exception as exc:  # one bad episode never stops the others
            results.append(FileResult(name, FAILED, f"{where}: unexpected "
                                      f"{type(exc).__name__}: {_one_line(exc)}",
                                      time.perf_counter() - began))
            continue
        edited.append(result)
        results.append(FileResult(name, DONE, None, time.perf_counter() - began,
                                  _constraint_error(state), stages=state.reports))
    if len(edited) == len(spans):
        return _write_file(edited, output, sizes, codec, results)
    return results


def _write_file(edited: list, output: str, sizes, codec, results: list[FileResult]):
    """Write the edited episodes as one data file; the records (all failed if it cannot)."""
    import pyarrow as pa

    try:
        lerobot.write_like(pa.concat_tables(edited), output, sizes, codec)
    except (OSError, pa.ArrowException) as exc:
        reason = f"{output}: cannot write it: {_one_line(exc)}"
        return [FileResult(r.path, FAILED, reason, r.seconds) for r in results]
    return results


def _read_data_file(source: str, source_name: str, total_episodes: int):
    """One data file's table, its episodes' row spans, row-group sizes and codec."""
    from laptraj.io.parquetfile import _read_table

    with open(source, "rb") as stream:
        table = _read_table(stream, source_name)
    spans = lerobot.episode_rows(table, source_name, total_episodes)
    sizes, codec = lerobot.row_groups(source)
    return table, spans, sizes, codec


def _edit_episode(table, first: int, stop: int, where: str, name: str,
                  chosen: tuple[str, str] | None, pipeline, read_options: ReadOptions,
                  precision: int | None, cache: dict[str, Any]):
    """Edit the rows ``first:stop`` of ``table``; the final state and the result table.

    ``chosen``: the episode's constraints (path, how messages name it) or
    None; ``cache``: the constraints files loaded so far, by path.
    """
    from laptraj.batch.work import _load_constraints
    from laptraj.constraints import empty, resolve
    from laptraj.io.parquetfile import from_table, output_table
    from laptraj.job import result_output, run

    loaded = from_table(table.slice(first, stop - first), where, read_options)
    cname = None
    if chosen is None:
        cset = empty()
        if any(stage.needs_constraints for stage, _ in pipeline.steps):
            raise InputError(f"{where}: no constraints: expected {name}.constraints.yaml "
                             "in the dataset folder or a shared -c file")
    else:
        cpath, cname = chosen
        if cpath not in cache:
            cache[cpath] = _load_constraints(cpath, cname)
        cset = cache[cpath]
    state = run(pipeline, loaded.trajectory, resolve(cset, loaded.trajectory),
                trajectory_name=where, constraints_name=cname)
    result = output_table(result_output(state, loaded), precision)
    if not result.schema.equals(table.schema) or result.num_rows != stop - first:
        raise InputError(f"{where}: the result has other samples or columns than the "
                         "episode; a dataset keeps its frames")
    return state, result


def _copy_others(dataset: lerobot.Dataset, target: str) -> None:
    """Copy every file of the dataset but its data files into ``target``, byte for byte."""
    root_real = os.path.realpath(dataset.root)
    data = set(dataset.data_files)
    for folder, dirs, files in os.walk(dataset.root, followlinks=False):
        rel_folder = os.path.relpath(folder, dataset.root)
        for d in sorted(dirs):
            full = os.path.join(folder, d)
            if os.path.islink(full):
                raise InputError(f"{full}: a symbolic link to a folder in the dataset; "
                                 "refusing to copy it")
            os.makedirs(os.path.join(target, rel_folder, d), exist_ok=True)
        for name in files:
            rel = os.path.normpath(os.path.join(rel_folder, name)).replace(os.sep, "/")
            if rel in data:
                continue
            full = os.path.join(folder, name)
            _check_input_link(full, full, root_real)
            shutil.copy2(full, os.path.join(target, *rel.split("/")))


def run_dataset(
    input_dir: str,
    output_dir: str,
    pipeline: Pipeline,
    *,
    shared_constraints: str | None = None,
    overwrite: bool = False,
    precision: int | None = None,
    columns: Sequence[str] | None = None,
    orientation: Any = None,
    normalize: bool = False,
    workers: int | None = None,
    scheduler: str | None = None,
    on_start: Callable[[int], None] | None = None,
    on_results: Callable[[list[FileResult]], None] | None = None,
) -> BatchReport:
    """Edit every episode of the LeRobot v3 dataset ``input_dir`` into ``output_dir``.

    The output is a dataset of the same layout: the data files with the
    edited columns (``columns``, default every floating-point column)
    replaced and every other column, row group and file unchanged. It is
    written whole or not at all; an existing output dataset is skipped
    unless ``overwrite``.

    Returns
    -------
    BatchReport
        One record per episode (``episode_000003``), with ``unit`` "episodes".

    Raises
    ------
    InputError
        pyarrow missing, a bad dataset layout or ``meta/info.json``, a
        constraints file for an episode that does not exist, a pipeline that
        changes the number of samples (``retime``), overlapping folders.
    """
    started = time.perf_counter()
    require("pyarrow", "laptraj[arrow]", "a LeRobot dataset")
    dataset = lerobot.open_dataset(input_dir)
    if "retime" in pipeline.names:
        raise InputError(f"{input_dir}: the retime stage changes an episode's frames; a "
                         "LeRobot dataset keeps them (fps in meta/info.json): leave retime out")
    check_folders(input_dir, output_dir)
    _check_data_files(dataset)
    _check_total(dataset)
    own = _episode_constraints(dataset)
    shared = (os.path.abspath(shared_constraints), shared_constraints) \
        if shared_constraints else None
    names = [EPISODE_NAME.format(k) for k in range(dataset.total_episodes)]
    order = {n: i for i, n in enumerate(names)}
    if on_start is not None:
        on_start(len(names))
    if os.path.lexists(output_dir) and not overwrite and \
            (not os.path.isdir(output_dir) or os.listdir(output_dir)):
        return _skipped(output_dir, names, on_results, started)
    target = os.path.abspath(output_dir.rstrip("/" + os.sep) or output_dir)
    parent = os.path.dirname(target)
    if not os.path.isdir(parent):
        raise InputError(f"{output_dir}: the folder {parent} does not exist")
    temp = tempfile.mkdtemp(prefix="." + os.path.basename(target) + ".", dir=parent)
    try:
        built = os.path.join(temp, "dataset")
        os.makedirs(built)
        _copy_others(dataset, built)
        config = pipeline.describe()
        options = {"precision": precision, "columns": list(columns) if columns else None,
                   "orientation": orientation, "normalize": normalize}
        own_named = {k: (os.path.abspath(v), v) for k, v in own.items()}
        results, came_from, used = _edit_files(dataset, built, own_named, shared, config,
                                               options, (workers, scheduler), on_results)
        if all(r.path in order for r in results):  # every file was split into episodes
            _check_episodes(results, came_from, names, dataset.total_episodes)
        if not any(r.status == FAILED for r in results):
            move_into_place(built, target, os.path.join(temp, "old"))
    finally:
        shutil.rmtree(temp, ignore_errors=True)
    results.sort(key=lambda r: order.get(r.path, -1))
    return BatchReport(tuple(results), time.perf_counter() - started, used, "episodes")


def _check_data_files(dataset: lerobot.Dataset) -> None:
    """Refuse a data file that is a link out of the dataset or not a regular file: a link
    to ``/dev/zero`` was read until memory ran out."""
    root_real = os.path.realpath(dataset.root)
    for rel in dataset.data_files:
        path = dataset.path(rel)
        _check_input_link(path, path, root_real)
        try:
            regular = stat.S_ISREG(os.stat(path).st_mode)
        except OSError as exc:
            raise InputError(f"{path}: cannot read it: {exc.strerror or exc}") from None
        if not regular:
            raise InputError(f"{path}: not a regular file (a device, a pipe or a folder); "
                             "refusing to read it")


def _check_total(dataset: lerobot.Dataset) -> None:
    """Refuse more episodes than the data files have frames (each episode has one at
    least): one error, where a ``total_episodes`` of 10**18 would name every episode.

    The frames are counted from the files' footers; a file whose footer cannot be read
    counts none here (it fails on its own when it is read).
    """
    import pyarrow.parquet as pq

    frames = 0
    for rel in dataset.data_files:
        try:
            frames += pq.read_metadata(dataset.path(rel)).num_rows
        except (OSError, ValueError):
            continue
    if dataset.total_episodes > frames:
        raise InputError(f"{dataset.path(lerobot.INFO)}: total_episodes "
                         f"{dataset.total_episodes} is more than the {frames} frames of the "
                         "data files (an episode has at least one)")


def _skipped(output_dir: str, names: Sequence[str], on_results, started: float) -> BatchReport:
    """The report of a run whose output dataset exists: every episode skipped."""
    reason = f"{output_dir}: the output dataset exists (use --overwrite to replace it)"
    skipped = [FileResult(n, SKIPPED, reason) for n in names]
    if on_results is not None:
        on_results(skipped)
    return BatchReport(tuple(skipped), time.perf_counter() - started, 0, "episodes")


def _edit_files(dataset: lerobot.Dataset, built: str, own_named, shared, config, options,
                executor_options: tuple[int | None, str | None], on_results):
    """Every data file through the executor into ``built``.

    Returns the records, the data files each record came from, and the
    number of workers used.
    """
    results: list[FileResult] = []
    with open_executor(*executor_options, tasks=len(dataset.data_files)) as (executor, used):
        futures = []
        for rel in dataset.data_files:
            out = os.path.join(built, *rel.split("/"))
            os.makedirs(os.path.dirname(out), exist_ok=True)
            futures.append((rel, executor.submit(
                process_data_file, os.path.abspath(dataset.path(rel)), dataset.path(rel),
                out, dataset.total_episodes, own_named,
                shared, config, options)))
        came_from: dict[str, list[str]] = {}
        for rel, future in futures:
            try:
                done = future.result()
            except Exception as exc:
                done = [FileResult(dataset.path(rel), FAILED, f"{dataset.path(rel)}: the "
                                   f"worker failed: {_one_line(exc)}")]
            for r in done:
                came_from.setdefault(r.path, []).append(dataset.path(rel))
            results.extend(done)
            if on_results is not None:
                on_results(done)
    return results, came_from, used


def _check_episodes(results: list[FileResult], came_from: Mapping[str, list[str]],
                    names: Sequence[str], total_episodes: int) -> None:
    """Mark episodes found in several data files, and add those found in none (in place)."""
    seen: set[str] = set()
    for i, r in enumerate(results):
        if r.path in seen:
            results[i] = FileResult(r.path, FAILED, f"{r.path}: in more than one data "
                                    f"file ({', '.join(came_from[r.path])})")
        seen.add(r.path)
    results.extend(FileResult(n, FAILED, f"{n}: in meta/info.json (total_episodes "
                              f"{total_episodes}) but in no data file")
                   for n in names if n not in seen)

