"""Numbers as text: one canonical form, whichever code path writes it.

The canonical form of a float is Python's ``repr``: the shortest string that
reads back to the same float, positional for decimal exponents from -4 to 15
(``0.0``, ``0.0001``, ``1234.5``), scientific otherwise (``1e-05``,
``1e+16``). Large tables are formatted in C: with pyarrow when it is
installed (its shortest digits are the same; the cells where its layout
differs from ``repr``, such as ``0`` for ``0.0`` or ``0.00001`` for
``1e-05``, are re-formatted by ``repr``), else by ``str`` of row lists.
The bytes never depend on the path: the tests compare both.

A fixed number of significant digits (``precision``) uses ``format(x, ".Pg")``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from typing import IO

import numpy as np

from laptraj.errors import InputError

#: Tables with at least this many cells are formatted with pyarrow when present.
ARROW_CELLS = 200_000
#: Set by :func:`prefer_arrow`: pyarrow for tables of any size.
_ARROW_ALWAYS = False


def prefer_arrow(enabled: bool = True) -> bool:
    """Use pyarrow for every table, small ones too, when it is installed.

    For a process that reads and writes many files (a batch worker), where
    pyarrow's import is paid once. The bytes written are the same either way.
    Returns whether pyarrow will be used.
    """
    global _ARROW_ALWAYS
    _ARROW_ALWAYS = bool(enabled) and arrow_available()
    return _ARROW_ALWAYS


def arrow_wanted(size: int, threshold: int) -> bool:
    """Whether to take the pyarrow path for an input or output of ``size``."""
    return (_ARROW_ALWAYS or size >= threshold) and arrow_available()
#: Rows formatted per chunk (bounds the memory of the pure-Python path).
CHUNK_ROWS = 65_536

#: The numbers a text cell may hold: decimal, optional exponent (what ``float``
#: reads, without its underscores or Unicode digits).
NUMBER = re.compile(r"[-+]?(?:(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?"
                    r"|(?i:inf|infinity|nan))")


def parse_number(cell: str) -> float | None:
    """The float of a text cell (surrounding blanks allowed), or None if it is not a number.

    ``1_000`` and non-ASCII digits are not numbers here, although Python's
    ``float`` reads them; ``inf`` and ``nan`` are (the caller refuses them as
    not finite).
    """
    text = cell.strip(" \t\r\n")
    if NUMBER.fullmatch(text) is None:
        return None
    return float(text)


def number_formatter(precision: int | None) -> Callable[[float], str]:
    """A function turning a float into its deterministic text form."""
    if precision is None:
        return repr
    if precision < 1:
        raise InputError(f"precision must be at least 1, got {precision}")
    spec = f".{precision}g"

    def fmt(value: float) -> str:
        text = format(value, spec)
        return "0" if text == "-0" else text

    return fmt


def arrow_available() -> bool:
    """Whether pyarrow and the modules laptraj uses import.

    Asked only where pyarrow would then be used (large tables, batch
    workers), so small inputs never pay its import. An installed but broken
    or blocked pyarrow counts as missing: the numpy path gives the same result.
    """
    try:
        import pyarrow.compute  # noqa: F401
        import pyarrow.csv  # noqa: F401
    except (ImportError, OSError):  # missing, blocked (None in sys.modules) or broken
        return False
    return True


def write_rows(stream: IO[bytes], table: np.ndarray, exact: Sequence[bool],
               precision: int | None, sep: str = ",", use_arrow: bool | None = None) -> None:
    """Write every row of ``table``, cells joined by ``sep``, one line each, as ASCII bytes.

    Parameters
    ----------
    stream : binary stream
    table : ndarray, shape (n, k)
    exact : sequence of bool, length k
        Columns always written in the shortest exact form (a time column),
        whatever ``precision`` says.
    precision : int or None
        Significant digits of the other columns; None: shortest exact form.
    use_arrow : bool or None
        Force (True) or refuse (False) the pyarrow path; None: pyarrow for
        large tables when it is installed. The bytes are the same either way.
    """
    table = np.asarray(table, dtype=float)
    n, k = table.shape
    if n == 0:
        return
    if precision is None or all(exact):
        if use_arrow is None:
            use_arrow = arrow_wanted(n * k, ARROW_CELLS)
        if use_arrow and arrow_available():
            _arrow_rows(stream, table, sep)
            return
        for i in range(0, n, CHUNK_ROWS):
            stream.write(_repr_rows(table[i:i + CHUNK_ROWS], sep).encode("ascii"))
        return
    number = number_formatter(precision)
    formats = [repr if e else number for e in exact]
    for i in range(0, n, CHUNK_ROWS):
        stream.write("".join(sep.join([f(v) for f, v in zip(formats, row, strict=True)]) + "\n"
                             for row in table[i:i + CHUNK_ROWS].tolist()).encode("ascii"))


def _repr_rows(chunk: np.ndarray, sep: str) -> str:
    # str() of a list of float lists formats every float by repr in C:
    # "[[a, b], [c, d]]" -> "a,b\nc,d\n".
    text = str(chunk.tolist())[2:-2]
    return text.replace("], [", "\n").replace(", ", sep) + "\n"


def arrow_strings(values: np.ndarray):
    """A pyarrow string array of the canonical forms of ``values`` (shape (n,)).

    pyarrow's shortest digits are ``repr``'s; its layout differs where it
    writes whole numbers without ``.0``, exponents without padding
    (``1e-7``), or switches between positional and scientific form at other
    exponents. Every cell outside the magnitude bands where both layouts
    agree (:func:`agreeing_bands`, checked once per process) is re-formatted
    by ``repr``: zeros, whole numbers in positional form, the exponents
    where the forms differ. A test compares every path with ``repr``.
    """
    import pyarrow as pa
    import pyarrow.compute as pc

    values = np.ascontiguousarray(values, dtype=float)
    strings = pc.cast(pa.array(values, type=pa.float64()), pa.string())
    mask = _differs(values)
    where = np.flatnonzero(mask)
    if not where.size:
        return strings
    fixed = pa.array([repr(v) for v in values[where].tolist()], type=pa.string())
    if where.size > FEW_CELLS:
        return pc.replace_with_mask(strings, pa.array(mask), fixed)
    # A few cells (a first time 0.0): the pieces between them, joined (cheaper than a mask).
    pieces, at = [], 0
    for k, i in enumerate(where.tolist()):
        pieces += [strings.slice(at, i - at), fixed.slice(k, 1)]
        at = i + 1
    pieces.append(strings.slice(at))
    return pa.concat_arrays(pieces)


def json_table(table: np.ndarray, rows: bool = True) -> str:
    """``json.dumps(table.tolist(), separators=(",", ":"))`` of a float table (n, k).

    A list of rows, or with ``rows=False`` (k == 1) a flat list of the
    numbers. The numbers are formatted in numpy, all at once
    (:func:`laptraj.io.shortest.json_numbers`: repr's bytes, faster than
    pyarrow's cast at a plan's few thousand numbers). A non-finite number
    is a ValueError, as for ``json.dumps(..., allow_nan=False)``.
    """
    return b"".join(json_pieces(table, rows)).decode("ascii")


def json_pieces(table: np.ndarray, rows: bool = True) -> list:
    """:func:`json_table` as pieces of ASCII bytes (bytes and uint8 arrays) to be
    joined (:func:`laptraj.io.shortest.json_pieces`), after the same checks."""
    from laptraj.io.shortest import json_pieces as pieces

    table = np.asarray(table, dtype=float)
    if not np.all(np.isfinite(table)):
        raise ValueError("Out of range float values are not JSON compliant")
    if not table.size:
        return [("[" + ",".join(["[]"] * len(table) if rows else []) + "]").encode()]
    return pieces(table, rows)


#: Up to this many re-formatted cells are joined in between pyarrow's, not masked in.
FEW_CELLS = 8


def _differs(values: np.ndarray) -> np.ndarray:
    """Where pyarrow's text of ``values`` may differ from ``repr`` (NaN included)."""
    magnitude = np.abs(values)
    agree = np.zeros(values.shape, dtype=bool)
    for low, high, fractional in agreeing_bands():
        inside = (magnitude > low) if low == 0.0 else (magnitude >= low)
        inside &= magnitude < high
        if fractional:
            inside &= values != np.trunc(values)
        agree |= inside
    return ~agree


def _agrees(values: np.ndarray) -> bool:
    """Whether pyarrow's text of every value is ``repr``'s (``not _differs(values).any()``),
    in a few passes when every magnitude lies in one band (an edit's coordinates)."""
    magnitude = np.abs(values)
    smallest, largest = float(magnitude.min()), float(magnitude.max())
    for low, high, fractional in agreeing_bands():
        if (smallest > low if low == 0.0 else smallest >= low) and largest < high:
            return not fractional or not np.any(values == np.trunc(values))
    return not _differs(values).any()


#: Magnitude bands where pyarrow's layout may equal ``repr``'s, with probes of each:
#: (low, high, whole numbers excluded, probes). Tiny and huge numbers are scientific in
#: both; the middle band is positional in both up to pyarrow's switch to scientific
#: form (found by the probes of each decade), whole numbers excluded (``1`` for ``1.0``).
_CANDIDATE_BANDS: tuple[tuple[float, float, bool, tuple[float, ...]], ...] = (
    (0.0, 1e-9, False, (5e-324, 2.2250738585072014e-308, 1.2345678901234567e-100,
                        9.999999999999999e-10, 1.5e-10, 1e-10)),
    (1e-4, 1e16, True, (0.1, 1 / 3, 2.5, 123.456, 0.00012345678901234567)),
    (1e16, math.inf, False, (1e16, 1.2345e16, 2.0**60, 1e22, 1.7976931348623157e308,
                             1.2345678901234567e100)),
)
_BANDS: tuple[tuple[float, float, bool], ...] | None = None


def agreeing_bands() -> tuple[tuple[float, float, bool], ...]:
    """The bands ``(low, high, whole numbers excluded)`` of magnitudes where pyarrow's
    shortest text equals ``repr``, as this pyarrow formats (probed once per process).

    A band where any probe differs is left out: its cells are formatted by ``repr``.
    """
    global _BANDS
    if _BANDS is None:
        _BANDS = tuple(_probe_band(low, high, fractional, probes)
                       for low, high, fractional, probes in _CANDIDATE_BANDS)
        _BANDS = tuple(b for b in _BANDS if b[0] < b[1])
    return _BANDS


def _probe_band(low: float, high: float, fractional: bool,
                probes: tuple[float, ...]) -> tuple[float, float, bool]:
    import pyarrow as pa
    import pyarrow.compute as pc

    if fractional:  # positional: one probe per decade, the band ends where pyarrow's does
        decades = range(math.floor(math.log10(low)), math.ceil(math.log10(high)))
        per_decade = [10.0**k * 1.2345678901234567 for k in decades]
        texts = pc.cast(pa.array(per_decade), pa.string()).to_pylist()
        for k, value, text in zip(decades, per_decade, texts, strict=True):
            if value == math.trunc(value) or text != repr(value):
                high = min(high, 10.0**k)
                break
    values = [v for p in probes for v in (p, -p) if low <= p < high]
    texts = pc.cast(pa.array(values, type=pa.float64()), pa.string()).to_pylist()
    if any(text != repr(v) for v, text in zip(values, texts, strict=True)):
        return (low, low, fractional)
    return (low, high, fractional)


#: Rows formatted per pyarrow chunk (bounds the memory of the strings).
ARROW_CHUNK_ROWS = 1 << 15


def _arrow_rows(stream: IO[bytes], table: np.ndarray, sep: str) -> None:
    from concurrent.futures import ThreadPoolExecutor

    import pyarrow as pa
    import pyarrow.csv as pcsv

    names = [f"c{j}" for j in range(table.shape[1])]
    options = pcsv.WriteOptions(include_header=False, quoting_style="none", delimiter=sep)
    if len(table) < CHUNK_ROWS:  # small: threads cost more than they save
        n = len(table)
        values = table.T.ravel()  # every column in one pass, column after column
        if _agrees(values):  # pyarrow's text is the canonical one: the writer formats
            columns = [pa.array(values[j * n:(j + 1) * n]) for j in range(len(names))]
        else:
            cells = arrow_strings(values)
            columns = [cells.slice(j * n, n) for j in range(len(names))]
        pcsv.write_csv(pa.table(columns, names=names), stream, options)
        return
    with ThreadPoolExecutor(max_workers=2) as pool:  # pyarrow releases the GIL
        for i in range(0, len(table), ARROW_CHUNK_ROWS):
            chunk = table[i:i + ARROW_CHUNK_ROWS]
            strings = list(pool.map(arrow_strings, (chunk[:, j] for j in range(len(names)))))
            pcsv.write_csv(pa.table(strings, names=names), stream, options)
