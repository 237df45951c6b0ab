"""CSV trajectories: a header row of column names, then one row per sample.

An optional time column is named ``t`` or ``time``. Lines starting with ``#``
and blank lines are skipped, as is anything after a ``#`` on a line; a UTF-8
byte-order mark is accepted. Lines end with a newline (LF or CR LF) or, in
old Mac files, a carriage return (CR) alone; a file mixing lone CRs with
newlines is an error. Header cells may be quoted (``"x,1"``): a
quoted name is a name even when it reads as a number (``"1e3"``), may hold a
comma, a quote (doubled) or a line break, and keeps its blanks. The writer
quotes exactly the names that need it, so every file laptraj writes reads
back to the same columns.

Cells are decimal numbers with an optional exponent (``1``, ``-0.5``,
``1e-3``); ``1_000``, ``0x10``, ``inf``, ``nan`` and empty cells are errors
naming the line and column. Large files are parsed in C (pyarrow when
installed, else numpy); small ones by numpy; a file either fast path
refuses is parsed line by line, which gives the exact error. Every path
reads the same numbers from the same file.
"""

from __future__ import annotations

import io
import math
import re
import warnings
from typing import IO

import numpy as np

from laptraj.errors import InputError, excerpt
from laptraj.io.memory import release_freed_memory
from laptraj.io.registry import Loaded, Output, ReadOptions
from laptraj.io.text import arrow_available, arrow_wanted, parse_number, write_rows
from laptraj.trajectory import TIME_COLUMNS, Trajectory

#: Inputs of at least this many bytes are parsed with pyarrow when it is installed.
ARROW_BYTES = 4_000_000

_BOM = b"\xef\xbb\xbf"
_CELL_END = re.compile(rb"[,\n]")
_TEXT = re.compile(rb"\S")


def read(stream: IO[bytes], source: str, options: ReadOptions) -> Loaded:
    """Read a CSV trajectory from a binary stream."""
    return Loaded(parse(stream.read(), source, **options.layout), "csv")


def parse(data: bytes, source: str, use_arrow: bool | None = None, **layout) -> Trajectory:
    """The trajectory of a CSV file's bytes.

    ``use_arrow`` forces (True) or refuses (False) the pyarrow parser; None
    uses it for large inputs when it is installed. The result is the same.
    ``layout``: ``orientation`` and ``normalize`` of :meth:`Trajectory.from_table`.
    """
    if len(data) >= ARROW_BYTES:
        release_freed_memory()  # the read's and the solve's temporaries, back at once
    if data.startswith(_BOM):
        data = data[len(_BOM):]
    if not data.isascii():
        _check_utf8(data, source)
    if b"\r" in data:
        data = _line_ends(data, source)
    start, line = _header_start(data, source)
    columns, end, header_lines = parse_header(data, start, source, line)
    _check_header(columns, source, line)
    names = [name for name, _ in columns]
    first = line + header_lines
    table = None
    if use_arrow is None:
        # Small inputs by numpy unless pyarrow is preferred (a batch worker, which imports
        # it once): a single small file does not pay pyarrow's import.
        use_arrow = arrow_wanted(len(data) - end, ARROW_BYTES)
    # The body is addressed by its offset in ``data``: a large file is never copied.
    comments = data.find(b"#", end) >= 0
    if not comments and _TEXT.search(data, end) is None:
        raise InputError(f"{source}: header only, no samples")
    if use_arrow and not comments:
        table = (_parse_cells(data, end, len(names)) if len(data) - end < ARROW_BYTES else None)
        if table is None:
            table = _parse_arrow(data, end, len(names))
    if table is None:
        table = _parse_numpy(data, end, len(names), comments)
    if table is None:
        table = _parse_slow(data, end, names, source, first)
    _check_time_order(names, table, data, end, source, first)
    # Read-only: the pipeline then takes the points as they are, without a copy of its own.
    table.setflags(write=False)

    def row_source(i: int) -> str:
        return f"{source}:{_row_line(data, end, first, i)}"

    return Trajectory.from_table(names, table, source, row_source=row_source, **layout)


def _line_ends(data: bytes, source: str) -> bytes:
    """The lines of a file that ends lines with carriage returns (CR).

    CR LF ends a line as LF does (the CR is stripped from the last cell). A
    file whose lines all end in a CR alone (old Mac files) is read with those
    as line ends; one mixing lone CRs with LFs is refused, naming the line:
    neither reading of it is safe.
    """
    if b"\n" not in data:
        return data.replace(b"\r", b"\n")
    if data.count(b"\r") == data.count(b"\r\n"):
        return data
    lone = re.search(rb"\r(?!\n)", data)
    assert lone is not None
    line = data.count(b"\n", 0, lone.start()) + 1
    raise InputError(f"{source}:{line}: a carriage return alone ends a line (old Mac line "
                     "endings) in a file whose other lines end with a newline: use one kind "
                     "of line ending")


def _lines(data: bytes, start: int = 0):
    """(line number from 0, start, end) of each line of ``data`` from ``start``."""
    k = 0
    while start < len(data):
        end = data.find(b"\n", start)
        if end < 0:
            end = len(data)
        yield k, start, end
        start = end + 1
        k += 1


def _header_start(data: bytes, source: str) -> tuple[int, int]:
    """Byte offset and 1-based line number of the header row."""
    if not data.strip():
        raise InputError(f"{source}: the file is empty")
    for k, start, end in _lines(data):
        text = data[start:end].strip()
        if text and not text.startswith(b"#"):
            return start, k + 1
    raise InputError(f"{source}: no header row (the file has only comments)")


def parse_header(data: bytes, start: int, source: str,
                 line: int) -> tuple[list[tuple[str, bool]], int, int]:
    """The header's cells as (name, quoted), the offset after it and its number of lines."""
    cells: list[tuple[str, bool]] = []
    i, n = start, len(data)
    lines = 1
    while True:
        while i < n and data[i] in b" \t":
            i += 1
        if i < n and data[i] == ord('"'):
            value = bytearray()
            i += 1
            while True:
                j = data.find(b'"', i)
                if j < 0:
                    raise InputError(f"{source}:{line}: the header has a quote that is not closed")
                value += data[i:j]
                if data[j + 1:j + 2] == b'"':
                    value += b'"'
                    i = j + 2
                    continue
                i = j + 1
                break
            lines += value.count(b"\n")
            while i < n and data[i] in b" \t\r":
                i += 1
            if i < n and data[i] not in b",\n":
                raise InputError(f"{source}:{line}: unexpected text after a quoted column name")
            cells.append((_decode(bytes(value), source, line), True))
        else:
            found = _CELL_END.search(data, i)
            j = found.start() if found else n
            cells.append((_decode(data[i:j], source, line).strip(), False))
            i = j
        if i >= n or data[i] == ord("\n"):
            return cells, min(i + 1, n), lines
        i += 1  # the comma


def _check_utf8(data: bytes, source: str) -> None:
    try:
        data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise InputError(f"{source}:{line}: not UTF-8 text") from None


def _decode(raw: bytes, source: str, line: int) -> str:
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(f"{source}:{line}: not UTF-8 text") from None


def _check_header(columns: list[tuple[str, bool]], source: str, line: int) -> None:
    for j, (name, quoted) in enumerate(columns):
        if not name and not quoted:
            raise InputError(f"{source}:{line}: column {j + 1} of the header has no name")
    if all(not quoted and parse_number(name) is not None for name, quoted in columns):
        raise InputError(
            f"{source}:{line}: the first row must name the columns (e.g. x,y,z), got "
            f"{columns[0][0]!r} (quote a name that reads as a number: \"1e3\")"
        )


def header_line(columns: list[str]) -> str:
    """The header row of ``columns``, quoting the names that need it."""
    return ",".join(_quote(c) for c in columns) + "\n"


def _quote(name: str) -> str:
    plain = (name and name == name.strip() and not any(ch in name for ch in ',"\n\r#')
             and parse_number(name) is None)
    return name if plain else '"' + name.replace('"', '""') + '"'


def _parse_arrow(data: bytes, start: int, width: int) -> np.ndarray | None:
    """All rows with pyarrow's C parser; None when anything is unusual or it is missing."""
    if not arrow_available():
        return None
    import pyarrow as pa
    import pyarrow.csv as pcsv

    names = [f"c{j}" for j in range(width)]
    try:
        table = pcsv.read_csv(
            pa.BufferReader(pa.py_buffer(data).slice(start)),
            # Threads only for large inputs: waking them costs more than a small file's parse.
            read_options=pcsv.ReadOptions(column_names=names,
                                          use_threads=len(data) - start >= ARROW_BYTES),
            parse_options=pcsv.ParseOptions(quote_char=False),
            convert_options=pcsv.ConvertOptions(
                column_types=dict.fromkeys(names, pa.float64()), null_values=[],
                strings_can_be_null=False, quoted_strings_can_be_null=False),
        )
    except (pa.ArrowInvalid, pa.ArrowTypeError, ValueError):
        return None
    if table.num_columns != width or any(c.null_count for c in table.columns):
        return None
    out = np.empty((table.num_rows, width))
    for j, column in enumerate(table.columns):
        out[:, j] = column.to_numpy()
    del table
    if len(data) - start >= ARROW_BYTES:  # give the parser's buffers back before the solve
        pa.default_memory_pool().release_unused()
    return out if np.all(np.isfinite(out)) else None


def _parse_cells(data: bytes, start: int, width: int) -> np.ndarray | None:
    """A small plain body (``a,b,c`` lines, each ended by a newline) by one pyarrow cast.

    numpy finds the commas and newlines, the cells between them become one
    string array and pyarrow's number parser (the one its CSV reader uses,
    without trimming blanks) converts them; a small file skips the CSV
    reader's set-up. None when anything is unusual (a blank line or cell,
    blanks, a carriage return, no final newline) or pyarrow is missing: the
    general readers then decide.
    """
    if not arrow_available() or not data.endswith(b"\n"):
        return None
    import pyarrow as pa
    import pyarrow.compute as pc

    body = np.frombuffer(data, dtype=np.uint8, offset=start)
    newline = body == ord("\n")
    cut = body == ord(",")
    cut |= newline
    ends = np.flatnonzero(cut)
    count = ends.size
    if count == 0 or count % width:
        return None
    # Each row's last cut a newline and no other newline: the other cuts are commas.
    if not (newline[ends[width - 1::width]].all()
            and np.count_nonzero(newline) == count // width):
        return None
    offsets = np.empty(count + 1, dtype=np.int32)
    offsets[0] = 0
    offsets[1:] = ends - np.arange(count)  # each cell's end once the cuts are removed
    cells = pa.StringArray.from_buffers(count, pa.py_buffer(offsets),
                                        pa.py_buffer(body[~cut]))
    try:
        values = pc.cast(cells, pa.float64()).to_numpy()
    except (pa.ArrowInvalid, pa.ArrowTypeError, ValueError):
        return None
    table = values.reshape(-1, width)
    return table if np.all(np.isfinite(table)) else None


def _parse_numpy(data: bytes, start: int, width: int, comments: bool) -> np.ndarray | None:
    """All rows with numpy's C parser; None when anything is unusual."""
    if data.find(b'"', start) >= 0 or data.find(b"_", start) >= 0:
        return None
    try:
        # Decoded chunk by chunk: a whole-file str (or StringIO) costs 1-4 bytes a character.
        raw = io.BytesIO(data)  # shares ``data`` (no copy) while it is only read
        raw.seek(start)
        text = io.TextIOWrapper(raw, encoding="ascii", newline="")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "input contained no data"
            table = np.loadtxt(text, delimiter=",", ndmin=2, dtype=float,
                               comments="#" if comments else None)
    except (ValueError, UnicodeDecodeError):
        return None
    if table.shape[0] == 0 or table.shape[1] != width or not np.all(np.isfinite(table)):
        return None
    return table


def _parse_slow(data: bytes, body: int, columns: list[str], source: str,
                first_line: int) -> np.ndarray:
    """Row by row from offset ``body``, to report the exact line and column of a bad cell."""
    rows = []
    for offset, start, end in _lines(data, body):
        number = first_line + offset
        raw = data[start:end].split(b"#", 1)[0]
        if not raw.strip():
            continue
        cells = _decode(raw, source, number).split(",")
        if len(cells) != len(columns):
            raise InputError(
                f"{source}:{number}: expected {len(columns)} values, got {len(cells)}"
            )
        row = []
        for name, cell in zip(columns, cells, strict=True):
            value = parse_number(cell)
            if value is None:
                raise InputError(
                    f"{source}:{number}: column {name!r}: not a number: {excerpt(cell.strip())}"
                )
            if not math.isfinite(value):
                raise InputError(
                    f"{source}:{number}: column {name!r}: not a finite number: "
                    f"{excerpt(cell.strip())}"
                )
            row.append(value)
        rows.append(row)
    if not rows:
        raise InputError(f"{source}: header only, no samples")
    return np.array(rows, dtype=float).reshape(len(rows), len(columns))


def _row_line(data: bytes, body: int, first_line: int, i: int) -> int:
    """The file line of data row ``i`` (blank and comment lines skipped)."""
    rows = (first_line + k for k, start, end in _lines(data, body)
            if data[start:end].split(b"#", 1)[0].strip())
    return next(r for k, r in enumerate(rows) if k == i)


def _check_time_order(columns: list[str], table: np.ndarray, data: bytes, body: int,
                      source: str, first_line: int) -> None:
    """Name the line of the first sample whose time does not increase."""
    names = [c for c in columns if c in TIME_COLUMNS]
    if len(names) != 1:
        return
    times = table[:, columns.index(names[0])]
    bad = np.flatnonzero(np.diff(times) <= 0)
    if not bad.size:
        return
    i = int(bad[0]) + 1
    line = _row_line(data, body, first_line, i)
    raise InputError(
        f"{source}:{line}: time must increase strictly, got {names[0]} = {float(times[i])!r} "
        f"after {float(times[i - 1])!r}"
    )


def write(stream: IO[bytes], output: Output, precision: int | None = None,
          use_arrow: bool | None = None) -> None:
    """Write a header and one row per sample; the time column always exact."""
    stream.write(header_line(output.columns).encode("utf-8"))
    exact = [c == output.times_key or c in output.exact for c in output.columns]
    write_rows(stream, output.table, exact, precision, use_arrow=use_arrow)
