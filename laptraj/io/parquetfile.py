"""Parquet trajectories through pyarrow (optional extra ``laptraj[arrow]``).

One table is one trajectory, a row per sample. Numeric scalar columns are
columns; a list column whose rows all have the same length (a fixed-size
list such as LeRobot's ``observation.state`` or ``action``) is expanded to
``name.0, name.1, ...``. The time column is ``t``, ``time`` or ``timestamp``.

Which columns are edited: ``--columns`` (names of scalar columns, list
columns or expanded ``name.k`` columns), else every floating-point column.
Every other column (integer indices, text, the time) is carried through
unchanged, and edited columns keep their Arrow type (a ``float32`` column is
written back as ``float32``). A retimed result has other rows than the
input, so it is written as a plain float64 table of its own columns.
"""

from __future__ import annotations

import dataclasses
import io
from typing import IO, Any

import numpy as np

from laptraj.errors import InputError
from laptraj.io.registry import Loaded, Output, ReadOptions
from laptraj.trajectory import Trajectory

#: Names of a time column, besides ``t`` and ``time``.
TIME_NAMES = ("t", "time", "timestamp")


@dataclasses.dataclass(frozen=True, eq=False)
class TableContext:
    """The input table and how its columns map to the trajectory's."""

    table: Any
    edited: tuple[tuple[str, int | None], ...]  # (arrow column, list index or None) per coordinate
    time: str | None
    names: tuple[str, ...]  # the trajectory's coordinate names, in order


def _read_table(stream: IO[bytes], source: str):
    import pyarrow as pa
    import pyarrow.parquet as pq

    data = stream.read()
    if not data:
        raise InputError(f"{source}: the file is empty")
    try:
        _check_unpacked(pq.read_metadata(pa.BufferReader(data)), source)
        return pq.read_table(pa.BufferReader(data))
    except (pa.ArrowInvalid, pa.ArrowException, OSError) as exc:
        raise InputError(f"{source}: not a readable Parquet file: {str(exc).splitlines()[0]}") \
            from None
    except UnicodeDecodeError:  # a column name in the footer
        raise InputError(f"{source}: not a readable Parquet file: a column name is not UTF-8") \
            from None


def _check_unpacked(meta, source: str) -> None:
    """Refuse a table that holds more values than ``bounded.limits.max_unpacked`` allows.

    Parquet's run-length and dictionary encodings and its compression store a
    column of 5e7 equal numbers in a few hundred kilobytes (the sizes its
    footer gives are of the encoded data); read, they are 400 MB. Every value
    is counted at 8 bytes (a float64), from the footer, before any is decoded.
    """
    from laptraj.io.bounded import limits

    # A column that repeats no field holds one value per row. Only a repeated (list)
    # column's count is read from its chunks' metadata, which pyarrow aborts the process
    # on when the footer is damaged (an uncaught C++ exception, not an ArrowException).
    repeated = [j for j in range(meta.num_columns)
                if meta.schema.column(j).max_repetition_level > 0]
    values = (meta.num_columns - len(repeated)) * meta.num_rows + sum(
        meta.row_group(i).column(j).num_values
        for i in range(meta.num_row_groups) for j in repeated)
    if values * 8 > limits.max_unpacked:
        raise InputError(f"{source}: the table holds {values} values ({values * 8} bytes "
                         f"as numbers), more than {limits.max_unpacked}, the limit for "
                         "compressed inputs (a quarter of laptraj --max-input-size SIZE, which "
                         "raises it)")


def _list_width(column, name: str, source: str) -> int | None:
    """The common length of a list column's rows; None when they differ."""
    import pyarrow as pa
    import pyarrow.compute as pc

    kind = column.type
    if pa.types.is_fixed_size_list(kind):
        return kind.list_size
    lengths = pc.list_value_length(column)
    if lengths.null_count:
        return None
    low, high = pc.min_max(lengths).values()
    return int(low.as_py()) if low.as_py() == high.as_py() else None


def _numbers(column, name: str, source: str) -> np.ndarray:
    import pyarrow as pa

    if column.null_count:
        chunks = column.chunks if hasattr(column, "chunks") else [column]
        offset = 0
        for chunk in chunks:
            if chunk.null_count:
                row = offset + next(i for i, v in enumerate(chunk.is_valid().to_pylist()) if not v)
                raise InputError(f"{source}: column {name!r}: row {row} is empty (null)")
            offset += len(chunk)
    if not (pa.types.is_floating(column.type) or pa.types.is_integer(column.type)):
        raise InputError(f"{source}: column {name!r} is not numeric ({column.type})")
    values = column.to_numpy().astype(float)
    if not np.all(np.isfinite(values)):
        row = int(np.flatnonzero(~np.isfinite(values))[0])
        raise InputError(f"{source}: column {name!r}: row {row} is not a finite number")
    return values


def _expanded(table, name: str, source: str) -> np.ndarray:
    """A list column as an (n, k) float array."""
    import pyarrow as pa
    import pyarrow.compute as pc

    column = table.column(name)
    width = _list_width(column, name, source)
    if width is None:
        raise InputError(f"{source}: column {name!r}: its lists differ in length or have "
                         "empty rows; only fixed-size lists can be expanded")
    flat = pc.list_flatten(column)
    if isinstance(flat, pa.ChunkedArray):
        flat = flat.combine_chunks()
    values = _numbers(flat, name, source)
    return values.reshape(len(table), width) if width else np.empty((len(table), 0))


def _is_list(kind) -> bool:
    import pyarrow as pa

    return pa.types.is_list(kind) or pa.types.is_large_list(kind) or \
        pa.types.is_fixed_size_list(kind)


def _chosen(table, options: ReadOptions, time: str | None,
            source: str) -> list[tuple[str, Any]]:
    """The edited columns: (name, None) for scalars, (name, k) for list elements."""
    import pyarrow as pa

    schema = table.schema
    if options.columns is None:
        out: list[Any] = []
        for field in schema:
            if field.name == time:
                continue
            if pa.types.is_floating(field.type):
                out.append((field.name, None))
            elif _is_list(field.type) and pa.types.is_floating(field.type.value_type):
                out.append((field.name, "all"))
        if not out:
            raise InputError(f"{source}: no floating-point columns to edit; name them with "
                             "--columns")
        return out
    out = []
    names = set(schema.names)
    for name in options.columns:
        if name in names:
            if name == time:
                raise InputError(f"{source}: --columns: {name!r} is the time column")
            kind = schema.field(name).type
            out.append((name, "all" if _is_list(kind) else None))
            continue
        base, _, index = name.rpartition(".")
        if base in names and index.isdigit() and _is_list(schema.field(base).type):
            out.append((base, int(index)))
            continue
        raise InputError(f"{source}: --columns: no column {name!r} (columns: "
                         f"{', '.join(schema.names)})")
    return out


def read(stream: IO[bytes], source: str, options: ReadOptions) -> Loaded:
    """Read a Parquet table as a trajectory."""
    return from_table(_read_table(stream, source), source, options)


def from_table(table, source: str, options: ReadOptions) -> Loaded:
    """A ``pyarrow.Table`` (or a slice of one, such as a dataset's episode) as a trajectory."""
    if table.num_rows == 0:
        raise InputError(f"{source}: the table has no rows")
    times_present = [n for n in TIME_NAMES if n in table.schema.names]
    time = times_present[0] if times_present else None
    if len(times_present) > 1:
        raise InputError(f"{source}: more than one time column ({', '.join(times_present)})")
    blocks: list[np.ndarray] = []
    edited: list[tuple[str, int | None]] = []
    names: list[str] = []
    for name, index in _chosen(table, options, time, source):
        if index is None:
            blocks.append(_numbers(table.column(name), name, source)[:, None])
            edited.append((name, None))
            names.append(name)
            continue
        values = _expanded(table, name, source)
        ks: list[int] = list(range(values.shape[1])) if index == "all" else [int(index)]
        for k in ks:
            if k >= values.shape[1]:
                raise InputError(f"{source}: --columns: {name}.{k}: the lists of {name!r} "
                                 f"have {values.shape[1]} elements")
            blocks.append(values[:, k:k + 1])
            edited.append((name, k))
            names.append(f"{name}.{k}")
    columns = list(names)
    table_values = np.hstack(blocks)
    if time is not None:
        times = _numbers(table.column(time), time, source)
        table_values = np.column_stack([times, table_values])
        columns = ["t", *columns]
        if "t" in names:
            raise InputError(f"{source}: an edited column is named 't', which is the time")
    trajectory = Trajectory.from_table(columns, table_values, source, **options.layout)
    context = TableContext(table, tuple(edited), time, tuple(names))
    return Loaded(trajectory, "parquet", context)


def _cast_like(values: np.ndarray, kind):
    import pyarrow as pa

    if pa.types.is_integer(kind):
        return pa.array(np.round(values).astype(kind.to_pandas_dtype()), type=kind)
    return pa.array(values, type=kind)


def write(stream: IO[bytes], output: Output, precision: int | None = None) -> None:
    """Write the input's table with the edited columns replaced, or a plain table."""
    import pyarrow.parquet as pq

    buffer = io.BytesIO()
    pq.write_table(output_table(output, precision), buffer)
    stream.write(buffer.getvalue())


def output_table(output: Output, precision: int | None = None):
    """The ``pyarrow.Table`` :func:`write` writes: the input's with edited columns replaced.

    A plain float64 table of the output's columns when there is no input
    table of the same rows and coordinates (a retimed result, another format).
    """
    import pyarrow as pa

    context = output.context
    table_values = np.asarray(output.table, dtype=float)
    if precision is not None:
        spec = f".{precision}g"
        table_values = np.array([float(format(v, spec)) for v in table_values.ravel().tolist()]
                                ).reshape(table_values.shape)
    if not isinstance(context, TableContext) or output.velocities is not None or \
            list(output.coordinates) != list(context.names) or \
            len(table_values) != context.table.num_rows:
        arrays = [pa.array(table_values[:, j]) for j in range(table_values.shape[1])]
        return pa.table(arrays, names=list(output.columns))
    table = context.table
    positions = table_values[:, [output.columns.index(c) for c in output.coordinates]]
    by_column: dict[str, dict[int | None, np.ndarray]] = {}
    for j, (name, index) in enumerate(context.edited):
        by_column.setdefault(name, {})[index] = positions[:, j]
    for name, parts in by_column.items():
        i = table.schema.get_field_index(name)
        field = table.schema.field(i)
        if None in parts:
            new = _cast_like(parts[None], field.type)
        else:
            values = _expanded(table, name, "output")
            for k, column in parts.items():
                values[:, k] = column
            kind = field.type
            flat = _cast_like(values.ravel(), kind.value_type)
            width = values.shape[1]
            if pa.types.is_fixed_size_list(kind):
                new = pa.FixedSizeListArray.from_arrays(flat, type=kind)
            else:
                offsets = pa.array(np.arange(0, values.size + 1, width, dtype=np.int32)
                                   if not pa.types.is_large_list(kind) else
                                   np.arange(0, values.size + 1, width, dtype=np.int64))
                cls = pa.LargeListArray if pa.types.is_large_list(kind) else pa.ListArray
                new = cls.from_arrays(offsets, flat, type=kind)
        table = table.set_column(i, field, new)
    return table
