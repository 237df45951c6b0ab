"""Path safety for a batch: folders that must not overlap, outputs that must not escape.

The output folder must not be the input folder, lie inside it or contain
it (:func:`check_folders`); every output path is the input's relative path
under the output folder, refused when it would leave it (``..``, an
absolute path, a symbolic link to a folder outside it; :func:`output_path`);
an input that is a symbolic link to a file outside the input folder is
refused.
"""

from __future__ import annotations

import os

from laptraj.errors import InputError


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
