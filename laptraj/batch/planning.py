"""Discovery and planning: which files, with which constraints, written where.

:func:`discover` lists the trajectory files of a folder; :func:`plan` pairs
each with its constraints (``<stem>.constraints.*`` beside it, else the
shared file) and its output path, and skips files whose output exists
(resuming an interrupted run) unless told to overwrite.
"""

from __future__ import annotations

import os
from collections.abc import Iterable

from laptraj.batch.paths import _check_input_link, check_folders, output_path
from laptraj.batch.records import FAILED, SKIPPED, FileResult, Job, Plan, _one_line
from laptraj.errors import InputError
from laptraj.io import registry

#: File name endings of trajectory files.
TRAJECTORY_SUFFIXES: tuple[str, ...] = registry.suffixes(
    [f.name for f in registry.FORMATS.values() if f.path_writer is None])  # not bags
#: Endings of a constraints file beside a trajectory (two present is an error).
CONSTRAINT_SUFFIXES: tuple[str, ...] = (".constraints.yaml", ".constraints.yml",
                                        ".constraints.csv")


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


def _constraints_for(name: str, input_real: str, shared_constraints: str | None,
                     needs_constraints: bool) -> tuple[str | None, str | None]:
    """A file's constraints: (absolute path, how messages name it), or (None, None)."""
    beside = constraints_beside(name)
    if beside is not None:
        _check_input_link(beside, beside, input_real)
        return os.path.abspath(beside), beside
    if shared_constraints:
        return os.path.abspath(shared_constraints), shared_constraints
    if needs_constraints:
        stem = os.path.splitext(os.path.basename(name))[0]
        raise InputError(f"{name}: no constraints: expected {stem}.constraints.yaml "
                         "beside it or a shared -c file")
    return None, None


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
        kinds = ", ".join(f"*{s}" for s in dict.fromkeys(TRAJECTORY_SUFFIXES))
        raise InputError(f"{input_dir}: no trajectory files ({kinds}) found{hint}")
    input_real = os.path.realpath(input_dir)
    output_root = os.path.abspath(output_dir)
    root_real = os.path.realpath(output_root)
    jobs: list[Job] = []
    decided: list[FileResult] = []
    for path in paths:
        name = os.path.join(input_dir, *path.split("/"))
        try:
            _check_input_link(name, name, input_real)
            if not os.path.isfile(name):
                raise InputError(f"{name}: cannot read it (a broken link or not a file)")
            cpath, cname = _constraints_for(name, input_real, shared_constraints,
                                            needs_constraints)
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
