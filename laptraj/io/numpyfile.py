"""NumPy trajectories: ``.npy`` (one (n, d) array) and ``.npz`` (named arrays).

``.npy``: a 2-D array of floats (or integers), one row per sample. It has no
column names: they are ``x0 .. x{d-1}``, or the names given with
``--columns`` (a name ``t`` or ``time`` makes that column the time).

``.npz``: either one 1-D array per column, named by the column (``t`` or
``time`` is the time column), or ``points`` (n, d) with optional
``columns`` (d names) and ``t`` (n times). The writer keeps the layout and
names it read.

Pickled (object) arrays are never loaded (``allow_pickle`` stays off).
"""

from __future__ import annotations

import io
import math
import tokenize
import zipfile
import zlib
from typing import IO

import numpy as np

from laptraj.errors import InputError, excerpt
from laptraj.io.registry import Loaded, Output, ReadOptions
from laptraj.trajectory import TIME_COLUMNS, Trajectory

_LAYOUT_POINTS, _LAYOUT_COLUMNS = "points", "columns"
#: What a damaged archive raises from ``zipfile`` and ``zlib`` (an unsupported method or
#: version, a name or CRC that does not match, a corrupt deflate stream; RuntimeError: a
#: member marked encrypted).
_DAMAGED = (OSError, EOFError, zipfile.BadZipFile, NotImplementedError, RuntimeError,
            zlib.error)


def _load(data: bytes, source: str):
    if not data:
        raise InputError(f"{source}: the file is empty")
    if data.startswith(b"\x93NUMPY"):
        _check_size(io.BytesIO(data), len(data), source, "")
    elif not data.startswith((b"PK\x03\x04", b"PK\x05\x06")):
        # numpy would take it for a pickle and say so, even of a CSV or Parquet file
        raise InputError(f"{source}: not a NumPy file (neither an .npy array nor an .npz "
                         "archive: it starts with neither's signature)")
    try:
        loaded = np.load(io.BytesIO(data), allow_pickle=False)
        if not isinstance(loaded, np.ndarray):
            _check_unpacked(loaded.zip.infolist(), source)
            for info in loaded.zip.infolist():
                if info.filename.endswith(".npy"):
                    what = f"{info.filename.removesuffix('.npy')!r}: "
                    try:
                        with loaded.zip.open(info) as member:
                            _check_size(member, info.file_size, source, what)
                    except _DAMAGED as exc:  # the member's header (a small one: all of it)
                        raise InputError(f"{source}: {what}not a readable NumPy array "
                                         f"({_damage(exc)})") from None
        return loaded
    except InputError:
        raise
    except ValueError as exc:
        text = str(exc)
        if "allow_pickle" in text or "pickle" in text.lower():
            raise InputError(f"{source}: holds Python objects (pickled arrays are not "
                             "read); expected numbers") from None
        raise InputError(f"{source}: not a readable NumPy file: {text.splitlines()[0]}") \
            from None
    except _DAMAGED as exc:
        raise InputError(f"{source}: not a readable NumPy file ({exc})") from None


def _damage(exc: BaseException) -> str:
    """What is wrong with an archive member, from ``zipfile``'s or ``zlib``'s error
    (for a member marked encrypted ``zipfile`` gives its ``ZipInfo`` repr)."""
    if isinstance(exc, RuntimeError) and "encrypted" in str(exc):
        return "it is marked encrypted: laptraj reads archives without a password"
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__


def _check_unpacked(members: list[zipfile.ZipInfo], source: str) -> None:
    """Refuse an archive that unpacks to more than ``bounded.limits.max_unpacked``.

    A few kilobytes of deflated zeros unpack to gigabytes (a compression bomb);
    the sizes the archive declares bound what its members can unpack to, so
    they are checked before any member is read.
    """
    from laptraj.io.bounded import limits

    total = sum(info.file_size for info in members)
    if total > limits.max_unpacked:
        raise InputError(f"{source}: the archive unpacks to {total} bytes, more than "
                         f"{limits.max_unpacked}, the limit for compressed inputs (a quarter "
                         "of laptraj --max-input-size SIZE, which raises it)")


def _check_size(stream: IO[bytes], size: int, source: str, what: str) -> None:
    """Refuse an array whose header promises more data than the file holds.

    A truncated file, or a forged header: numpy allocates the array before it
    reads the data (1.46 TiB for a 1 kB file whose header says shape (1e11, 2)).
    ``size``: the bytes of the file or archive member that ``stream`` reads.
    """
    fmt = np.lib.format
    try:
        version = fmt.read_magic(stream)
        if version not in ((1, 0), (2, 0)):
            return  # numpy's own reader decides
        read_header = fmt.read_array_header_1_0 if version == (1, 0) else \
            fmt.read_array_header_2_0
        shape, _, dtype = read_header(stream)
    except (SyntaxError, tokenize.TokenError):  # a damaged header, from numpy's parser
        raise InputError(f"{source}: {what}not a readable NumPy file: its header is not a "
                         "Python dictionary literal") from None
    except (ValueError, EOFError) as exc:
        raise InputError(f"{source}: {what}not a readable NumPy file: "
                         f"{excerpt(str(exc) or 'a short header', 80)}") from None
    if dtype.hasobject:
        return  # refused on loading (allow_pickle stays off)
    need = math.prod(shape) * dtype.itemsize
    have = size - stream.tell()
    if need > have:
        raise InputError(f"{source}: {what}not a readable NumPy file: truncated: the header "
                         f"gives shape {shape} "
                         f"({need} bytes of data), the file holds {max(have, 0)}")


def _numbers(array: np.ndarray, source: str, what: str) -> np.ndarray:
    if array.dtype.kind not in "fiu" or array.dtype.names is not None:
        raise InputError(f"{source}: {what}: expected numbers, got dtype {array.dtype}")
    values = np.asarray(array, dtype=float)
    if not np.all(np.isfinite(values)):
        bad = np.argwhere(~np.isfinite(values))[0]
        raise InputError(f"{source}: {what}: non-finite value at index "
                         f"{tuple(int(i) for i in bad)}")
    return values


def _names(options: ReadOptions, d: int, source: str) -> list[str]:
    if options.columns is None:
        return [f"x{j}" for j in range(d)]
    if len(options.columns) != d:
        raise InputError(f"{source}: --columns names {len(options.columns)} columns, the "
                         f"array has {d}")
    return list(options.columns)


def read(stream: IO[bytes], source: str, options: ReadOptions) -> Loaded:
    """Read a ``.npy`` or ``.npz`` file from a binary stream (the content decides which)."""
    data = stream.read()
    loaded = _load(data, source)
    if isinstance(loaded, np.ndarray):
        return Loaded(_from_array(loaded, source, options), "npy")
    with loaded as archive:
        return _from_archive(archive, source, options)


def _from_array(array: np.ndarray, source: str, options: ReadOptions) -> Trajectory:
    if array.ndim != 2:
        raise InputError(f"{source}: expected a 2-D array (samples x columns), got shape "
                         f"{array.shape}")
    table = _numbers(array, source, "the array")
    return Trajectory.from_table(_names(options, table.shape[1], source), table, source,
                                 **options.layout)


def _from_archive(archive, source: str, options: ReadOptions) -> Loaded:
    keys = list(archive.files)
    if not keys:
        raise InputError(f"{source}: the archive holds no arrays")
    if "points" in keys:
        return _from_points_archive(archive, keys, source, options)
    arrays: list[np.ndarray] = []
    for key in keys:
        array = _member(archive, key, source)
        if array.ndim != 1:
            raise InputError(f"{source}: {key!r}: expected a 1-D array (one value per "
                             f"sample), got shape {array.shape}")
        if arrays and len(array) != len(arrays[0]):
            raise InputError(f"{source}: {key!r}: has {len(array)} values, {keys[0]!r} has "
                             f"{len(arrays[0])}")
        arrays.append(_numbers(array, source, repr(key)))
    trajectory = Trajectory.from_table(keys, np.column_stack(arrays), source, **options.layout)
    return Loaded(trajectory, "npz", _LAYOUT_COLUMNS)


def _member(archive, key: str, source: str) -> np.ndarray:
    """One array of an archive; a member that is not an ``.npy`` array is an error
    (numpy gives its bytes)."""
    try:
        array = archive[key]
    except ValueError as exc:  # an object array: numpy refuses it without allow_pickle
        if "pickle" not in str(exc):
            raise InputError(f"{source}: {key!r}: not a readable NumPy array: "
                             f"{excerpt(str(exc), 80)}") from None
        raise InputError(f"{source}: {key!r}: holds Python objects (pickled arrays are not "
                         "read); expected numbers") from None
    except _DAMAGED as exc:  # the member's bytes, read only now
        raise InputError(f"{source}: {key!r}: not a readable NumPy array "
                         f"({_damage(exc)})") from None
    if not isinstance(array, np.ndarray):
        raise InputError(f"{source}: {key!r}: not a NumPy array (the archive's member is "
                         "not an .npy file)")
    return array


def _from_points_archive(archive, keys: list, source: str, options: ReadOptions) -> Loaded:
    """An archive holding ``points`` (n, k), optional ``columns`` and ``t`` or ``time``."""
    unknown = sorted(set(keys) - {"points", "columns", "t", "time"})
    if unknown:
        raise InputError(f"{source}: unexpected array {unknown[0]!r} beside 'points' "
                         "(expected columns, t)")
    points = _member(archive, "points", source)
    if points.ndim != 2:
        raise InputError(f"{source}: 'points': expected a 2-D array, got shape "
                         f"{points.shape}")
    table = _numbers(points, source, "'points'")
    if "columns" in keys:
        names = _member(archive, "columns", source)
        if names.dtype.kind not in "US" or names.shape != (table.shape[1],):
            raise InputError(f"{source}: 'columns': expected {table.shape[1]} names, got "
                             f"dtype {names.dtype}, shape {names.shape}")
        columns = [str(c) for c in names.tolist()]
    else:
        columns = _names(options, table.shape[1], source)
    time_keys = [k for k in ("t", "time") if k in keys]
    if len(time_keys) > 1:
        raise InputError(f"{source}: give times as 't' or 'time', not both")
    if time_keys:
        times = _member(archive, time_keys[0], source)
        if times.shape != (table.shape[0],):
            raise InputError(f"{source}: '{time_keys[0]}': expected {table.shape[0]} "
                             f"times, got shape {times.shape}")
        table = np.column_stack([_numbers(times, source, f"'{time_keys[0]}'"), table])
        columns = [time_keys[0], *columns]
    trajectory = Trajectory.from_table(columns, table, source, **options.layout)
    return Loaded(trajectory, "npz", _LAYOUT_POINTS)


def write_npy(stream: IO[bytes], output: Output, precision: int | None = None) -> None:
    """Write the table as one (n, k) float64 array."""
    np.save(stream, _rounded(output.table, precision), allow_pickle=False)


def write_npz(stream: IO[bytes], output: Output, precision: int | None = None) -> None:
    """Write one array per column, or ``points`` + ``columns`` + ``t`` if that was read."""
    table = _rounded(output.table, precision)
    columns = list(output.columns)
    points_layout = output.context == _LAYOUT_POINTS or \
        any(c in ("points", "columns") for c in columns)
    if points_layout:
        arrays = {}
        keep = [j for j, c in enumerate(columns) if c not in TIME_COLUMNS]
        arrays["points"] = table[:, keep]
        arrays["columns"] = np.array([columns[j] for j in keep])
        for j, c in enumerate(columns):
            if c in TIME_COLUMNS:
                arrays[c] = table[:, j]
    else:
        arrays = {c: table[:, j] for j, c in enumerate(columns)}
    np.savez(stream, **arrays)  # type: ignore[arg-type]


def _rounded(table: np.ndarray, precision: int | None) -> np.ndarray:
    table = np.ascontiguousarray(table, dtype=float)
    if precision is None:
        return table
    spec = f".{precision}g"
    flat = [float(format(v, spec)) for v in table.ravel().tolist()]
    return np.array(flat, dtype=float).reshape(table.shape)
